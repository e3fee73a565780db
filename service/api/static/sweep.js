/* Sweep page: values against budget per configuration, a parallel-coordinates view of settings and results,
 * the leaderboard, cancel. */
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const match = location.pathname.match(/\/sweeps\/(\d+)/);
  const sweepId = match ? Number(match[1]) : null;
  const LEADERS = 10;
  let sweep = null, results = null;

  PS.header("sweeps");

  const short = (path) => path.split(".").slice(-1)[0];
  const interval = (pair) => pair ? `[${PS.num(pair[0])}, ${PS.num(pair[1])}]` : "–";
  const settings = (values) => Object.entries(values).map(([k, v]) =>
    `${PS.esc(short(k))}=${PS.esc(typeof v === "number" ? PS.num(v) : JSON.stringify(v))}`).join(", ");

  function renderSweep() {
    const spec = sweep.spec, p = sweep.progress;
    document.title = `polsearch · ${sweep.name}`;
    $("title").textContent = `${sweep.name} #${sweep.id}`;
    $("state").innerHTML = PS.badge(sweep.state);
    $("cancel").classList.toggle("hidden", sweep.state !== "running" || !PS.mayChange(sweep.owner));
    const facts = [
      ["base", `${PS.esc(spec.base.algorithm.name)} on ${PS.esc(spec.base.objective.name)}`],
      ["searcher", `${PS.esc(spec.searcher.name)}, ${p.started} of ${p.configurations} configurations started`],
      ["rungs", sweep.budgets.map((b, k) => `${PS.num(b)} ${PS.esc(spec.schedule.resource)}: ${p.judged[k]} judged`)
        .join(" · ")],
      ["seeds", PS.esc(spec.seeds.join(", "))], ["compared on", PS.esc(sweep.measured_on)],
      ["owner", PS.esc(sweep.owner ?? "–")],
      ["jobs", Object.entries(p.states).map(([s, n]) => `${n} ${PS.esc(s)}`).join(", ") || "–"],
    ];
    $("facts").innerHTML = facts.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("");
  }

  function renderRungs() {
    const budgets = results.rungs.map((r) => r.budget);
    const curves = {};
    results.rungs.forEach((rung, k) => rung.entries.forEach((e) => {
      if (!e.judged) return;
      (curves[e.config] = curves[e.config] || {x: [], y: []});
      curves[e.config].x.push(budgets[k]);
      curves[e.config].y.push(e.mean);
    }));
    const order = results.leaderboard.map((r) => r.config);
    const series = order.filter((c) => curves[c]).map((c) => ({name: `config ${c}`, x: curves[c].x, y: curves[c].y}));
    PSChart.lines($("rungs"), {series, xLabel: sweep.spec.schedule.resource, yLabel: `${results.measured_on} value`,
                               hidden: series.slice(LEADERS).map((s) => s.name)});
  }

  // Parallel coordinates drawn as SVG lines (Plotly's parcoords needs WebGL, which not every browser has):
  // one polyline per configuration through its settings scaled to each axis's range, coloured by its value.
  const COLOURS = ["#440154", "#482878", "#3e4989", "#31688e", "#26828e", "#1f9e89", "#35b779", "#6ece58",
                   "#b5de2b", "#fde725"];

  function renderParallel() {
    const rows = results.leaderboard.filter((r) => r.mean !== null);
    if (!rows.length) { $("parallel").textContent = "No configuration judged yet."; return; }
    const axes = Object.entries(sweep.spec.space).map(([path, dim]) => {
      if (dim.type === "choice") {
        const labels = dim.values.map((v) => JSON.stringify(v));
        return {label: short(path), values: rows.map((r) => labels.indexOf(JSON.stringify(r.values[path]))),
                ticks: labels};
      }
      const values = rows.map((r) => r.values[path]);
      return dim.log ? {label: `log10 ${short(path)}`, values: values.map(Math.log10)} : {label: short(path), values};
    });
    axes.push({label: "rung", values: rows.map((r) => r.rung)});
    axes.push({label: "value", values: rows.map((r) => r.mean)});
    const scaled = axes.map((axis) => {
      const lo = Math.min(...axis.values), hi = Math.max(...axis.values);
      return axis.values.map((v) => hi > lo ? (v - lo) / (hi - lo) : 0.5);
    });
    const value = scaled[scaled.length - 1];
    const traces = COLOURS.map((colour, bin) => ({type: "scatter", mode: "lines", name: `value bin ${bin + 1}`,
      x: [], y: [], line: {color: colour, width: 1.5}, hoverinfo: "skip", showlegend: false,
      meta: {series: `bin ${bin}`, role: "line"}}));
    rows.forEach((row, i) => {
      const trace = traces[Math.min(COLOURS.length - 1, Math.floor(value[i] * COLOURS.length))];
      axes.forEach((_, a) => { trace.x.push(a); trace.y.push(scaled[a][i]); });
      trace.x.push(null); trace.y.push(null);
    });
    const ends = axes.flatMap((axis, a) => {
      const lo = Math.min(...axis.values), hi = Math.max(...axis.values);
      const text = (v) => axis.ticks ? axis.ticks[v] : PS.num(v);
      return [{x: a, y: 1.04, text: text(hi), showarrow: false, font: {size: 10}},
              {x: a, y: -0.04, text: text(lo), showarrow: false, font: {size: 10}}];
    });
    Plotly.react($("parallel"), traces.filter((t) => t.x.length), {
      height: 340, margin: {l: 40, r: 40, t: 30, b: 50}, annotations: ends, plot_bgcolor: "#fff",
      xaxis: {tickvals: axes.map((_, a) => a), ticktext: axes.map((axis) => axis.label), range: [-0.2, axes.length - 0.8],
              showgrid: true, gridcolor: "#8c959f", zeroline: false},
      yaxis: {visible: false, range: [-0.1, 1.1]}}, {responsive: true, displaylogo: false});
    $("parallel").dataset.axes = JSON.stringify(axes.map((axis) => axis.label));
  }

  function renderLeaderboard() {
    $("leaderboard").querySelector("tbody").innerHTML = results.leaderboard.length ? results.leaderboard.map((r, i) =>
      `<tr data-config="${r.config}"><td class="num">${i + 1}</td><td class="num">${r.config}</td>
       <td class="num">${PS.num(r.budget)}</td><td class="num">${r.mean === null ? "failed" : PS.num(r.mean)}</td>
       <td>${interval(r.interval)}</td><td>${settings(r.values)}</td></tr>`).join("")
      : `<tr><td colspan="6" class="muted">No configuration judged yet.</td></tr>`;
    const ready = results.leaderboard.some((r) => r.mean !== null);
    $("best-spec").classList.toggle("hidden", !ready);
    $("best-spec").href = `/v1/sweeps/${sweepId}/best-spec`;
  }

  $("cancel").addEventListener("click", async () => {
    try {
      sweep = await PS.api(`/v1/sweeps/${sweepId}/cancel`, {method: "POST"});
      renderSweep();
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
    }
  });

  PS.poll(async () => {
    try {
      [sweep, results] = await Promise.all([PS.api(`/v1/sweeps/${sweepId}`), PS.api(`/v1/sweeps/${sweepId}/results`)]);
      renderSweep();
      renderRungs();
      renderParallel();
      renderLeaderboard();
      $("error").classList.add("hidden");
      document.body.dataset.loaded = "true";
      return sweep.state === "running";
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
      document.body.dataset.loaded = "true";
      return error.status !== 404;
    }
  });
})();
