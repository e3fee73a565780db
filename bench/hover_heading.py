"""Trained hover gains flown at another heading: per scenario, crashes, and which control saturates for how long.

    python bench/hover_heading.py --rows rows.json [--heading into_wind] [--held-out 32] [--held-out-seed 9000]
                                  [--spec examples/hover-moderate.json] [--show 4]

``--rows`` is what ``bench/hover_moderate.py --json`` wrote: one row per job
seed with its ``best_params``. Each seed's gains fly the job file's objective
(``--spec``) with ``heading`` replaced by ``--heading`` on the held-out
scenarios ``validation_seeds(--held-out-seed, --held-out)`` (the same set
``bench/hover_moderate.py`` scores on), through
``polsearch.simulators.flight_log.record_flight``, the episode ``POST
/v1/evaluate`` and the flight replay score. Printed per job seed: the mean,
median and worst RMS position error and the crashes; then for the
``--show`` worst scenarios of each seed: the wind direction, the RMS, when
and why the flight ended, and per control (collective, longitudinal and
lateral cyclic, pedals) the fraction of steps at the stop (|u| >= 1) and
the longest run at the stop in seconds.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import pathlib
import statistics
import sys
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != pathlib.Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.hover_moderate import HELD_OUT_SEED  # noqa: E402
from polsearch.service.engine.seeds import validation_seeds  # noqa: E402
from polsearch.simulators.flight_log import record_flight  # noqa: E402
from polsearch.simulators.hover_objective import HelicopterHover  # noqa: E402

def fly(args: tuple[dict[str, Any], list[float], int]) -> dict[str, Any]:
    """One held-out flight: RMS, crash, and per control the share of steps at the stop and the longest such run."""
    objective_params, gains, seed = args
    objective = HelicopterHover(**objective_params)
    log = record_flight(gains, seed, env_params=objective.params, integral=objective.integral)
    saturation = {}
    for name, values in log.controls.items():
        stopped = np.abs(np.asarray(values, dtype=float)) >= 1.0
        longest = run = 0
        for flag in stopped:
            run = run + 1 if flag else 0
            longest = max(longest, run)
        saturation[name] = {"fraction": float(stopped.mean()), "longest_s": longest * log.dt}
    return {"seed": seed, "rms_m": log.metrics["rms_position_m"], "crashed": bool(log.metrics["crashed"]),
            "termination": log.metrics.get("termination", ""), "t_end_s": len(log.t) * log.dt,
            "wind_dir_deg": log.metrics["wind_dir_deg"], "saturation": saturation}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", required=True)
    parser.add_argument("--spec", default=str(ROOT / "examples" / "hover-moderate.json"))
    parser.add_argument("--heading", default="into_wind")
    parser.add_argument("--held-out", type=int, default=32)
    parser.add_argument("--held-out-seed", type=int, default=HELD_OUT_SEED)
    parser.add_argument("--show", type=int, default=4, help="worst scenarios shown per job seed")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    objective_params = {**json.loads(pathlib.Path(args.spec).read_text())["objective"]["params"],
                        "heading": args.heading}
    seeds = validation_seeds(args.held_out_seed, args.held_out)
    rows = json.loads(pathlib.Path(args.rows).read_text())
    print(f"== gains of {args.rows} at heading {args.heading!r}: {json.dumps(objective_params)}; "
          f"{args.held_out} held-out scenarios (validation_seeds({args.held_out_seed}))")
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for row in rows:
            flights = pool.map(fly, [(objective_params, row["best_params"], s) for s in seeds])
            rms = [f["rms_m"] for f in flights]
            print(f"job seed {row['seed']:5d}  rms mean {statistics.fmean(rms):.3f} m  median "
                  f"{statistics.median(rms):.3f}  worst {max(rms):.3f}  crashes "
                  f"{sum(f['crashed'] for f in flights)} of {len(flights)}", flush=True)
            for f in sorted(flights, key=lambda f: (not f["crashed"], -f["rms_m"]))[:args.show]:
                stops = "  ".join(f"{name} {100 * s['fraction']:4.1f}% (longest {s['longest_s']:.2f} s)"
                                  for name, s in f["saturation"].items())
                end = f"crashed at {f['t_end_s']:.1f} s ({f['termination']})" if f["crashed"] else "held"
                print(f"    scenario {f['seed']:10d}  wind from {f['wind_dir_deg']:5.0f} deg  rms {f['rms_m']:6.3f} m  "
                      f"{end}; at the stop: {stops}")


if __name__ == "__main__":
    main()
