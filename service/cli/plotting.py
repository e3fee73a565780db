"""``polsearch plot``: a job's learning curve, or its hover flight, as an image file for reports.

Needs matplotlib (the optional extra ``plot``); it is imported only when a plot
is drawn, and its object-oriented API is used (no pyplot state, no GUI backend).
The data come from the server: ``GET /v1/jobs/{id}``, ``/curve`` and ``/replay``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx

from service.cli.client import Client, ClientError, ServerUnreachable, error_message

CURVE_SERIES = (("best", "best of population", "-"), ("mean", "population mean", "-"),
                ("incumbent", "incumbent", "-"), ("validation", "validation (held out)", "-"),
                ("best_so_far", "best so far", "--"))
X_AXES = (("evaluations", "evaluations"), ("elapsed_s", "wall time (s)"))
CURVE_POINTS = 2000
DPI = 120


class PlotError(ValueError):
    """A plot cannot be made: matplotlib is missing or the output file type is unknown."""


def plot_job(client_or_url: Client | str, job_id: int | str, out: str | Path,
             replay_seed: int | None = None) -> Path:
    """Save job ``job_id``'s learning curve, or with ``replay_seed`` its hover flight on that scenario, to ``out``.

    ``client_or_url`` is a :class:`service.cli.client.Client` or the server's base URL.
    The file type follows the extension of ``out`` (``.png``, ``.pdf``, ``.svg``, ...).
    Raises :class:`PlotError` (no matplotlib, unknown file type) and
    :class:`~service.cli.client.ClientError` (the server's answer, e.g. 404 or 409).
    """
    out = Path(out)
    _check_file_type(out)
    base_url = client_or_url if isinstance(client_or_url, str) else client_or_url.base_url
    with httpx.Client(base_url=base_url.rstrip("/"), timeout=120.0) as http:
        job = _get(http, f"/v1/jobs/{job_id}")
        if replay_seed is None:
            figure = learning_curve_figure(job, _get(
                http, f"/v1/jobs/{job_id}/curve", {"max_points": CURVE_POINTS}))
        else:
            figure = flight_figure(job, _get(http, f"/v1/jobs/{job_id}/replay", {"seed": replay_seed}))
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=DPI)
    return out


def learning_curve_figure(job: dict[str, Any], curve: dict[str, Any]) -> Any:
    """Two panels, return against evaluations and against wall time, with the five curve series."""
    figure = _figure_class()(figsize=(12, 4.5), layout="constrained")
    axes = figure.subplots(1, 2, sharey=True)
    for ax, (x_key, x_label) in zip(axes, X_AXES):
        for name, label, style in CURVE_SERIES:
            series = curve["series"][name]
            ax.plot(series[x_key], series["value"], style, label=label, linewidth=1.3)
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("return")
    axes[0].legend(loc="best", fontsize="small")
    note = f", downsampled to {CURVE_POINTS} points per series" if curve["iterations"] > CURVE_POINTS else ""
    figure.suptitle(f"{_title(job)}: {curve['iterations']} iterations{note}")
    return figure


def flight_figure(job: dict[str, Any], replay: dict[str, Any]) -> Any:
    """Four panels of one hover flight: position error, top view of the track, attitude, stick offsets."""
    figure = _figure_class()(figsize=(12, 8), layout="constrained")
    (position, track), (attitude, controls) = figure.subplots(2, 2)
    t = replay["t"]
    for ax, group, labels, unit in (
            (position, "position_error_m", {"x": "x forward", "y": "y right", "z": "z down"}, "error (m)"),
            (attitude, "attitude_deg", {"phi": "roll φ", "theta": "pitch θ", "psi": "heading ψ"}, "angle (deg)"),
            (controls, "controls", {"collective": "collective", "elevator": "longitudinal",
                                    "aileron": "lateral", "rudder": "pedals"}, "stick offset from trim")):
        for key, label in labels.items():
            ax.plot(t, replay[group][key], label=label, linewidth=1.2)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    north, east = replay["track_m"]["north"], replay["track_m"]["east"]
    track.plot(east, north, linewidth=1.2, label="track")
    track.plot([0.0], [0.0], "o", color="tab:red", label="target")
    if north:
        track.plot([east[0]], [north[0]], "o", color="tab:green", label="start")
    track.set_aspect("equal", adjustable="datalim")
    track.set_xlabel("east (m)")
    track.set_ylabel("north (m)")
    track.grid(alpha=0.3)
    track.legend(fontsize="small")
    m = replay["metrics"]
    outcome = f"crashed ({m['termination']})" if m.get("crashed") else "no crash"
    figure.suptitle(f"{_title(job)}, scenario {replay['seed']}\nreturn {m['return']:.4g}, "
                    f"RMS position {m['rms_position_m']:.3g} m, RMS yaw {m['rms_yaw_deg']:.3g} deg, {outcome}")
    return figure


def _title(job: dict[str, Any]) -> str:
    spec = job.get("spec", {})
    return (f"job {job['id']} {job['name']} ({spec.get('algorithm', {}).get('name')} on "
            f"{spec.get('objective', {}).get('name')}, {job['state']})")


def _figure_class() -> Any:
    """matplotlib's Figure class; :class:`PlotError` with the install command when it is missing."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotError("plotting needs matplotlib: pip install 'polsearch[plot]'") from None
    return Figure


def _check_file_type(out: Path) -> None:
    """:class:`PlotError` unless matplotlib can write files of ``out``'s extension."""
    _figure_class()
    from matplotlib.backend_bases import FigureCanvasBase

    supported = FigureCanvasBase.get_supported_filetypes()
    if out.suffix.lstrip(".").lower() not in supported:
        raise PlotError(f"output {str(out)!r}: the file type must be one of {', '.join(sorted(supported))}")


def _get(http: httpx.Client, path: str, params: dict[str, Any] | None = None) -> Any:
    """GET ``path`` as JSON; the server's error as :class:`ClientError`."""
    try:
        response = http.get(path, params=params)
    except httpx.TransportError as exc:
        raise ServerUnreachable(str(http.base_url), str(exc) or type(exc).__name__) from exc
    if response.is_error:
        try:
            detail = response.json().get("detail", response.text)
        except (ValueError, AttributeError):
            detail = response.text
        raise ClientError(response.status_code, error_message(detail) or response.reason_phrase, detail)
    return response.json()
