/* Job page: progress, learning curve, best parameters, spec, iterations table, cancel. */
"use strict";

(() => {
  const PAGE = 25;
  const CURVE_POINTS = 1000;
  const SERIES = [
    {name: "best", label: "best of population"},
    {name: "mean", label: "population mean"},
    {name: "incumbent", label: "incumbent"},
    {name: "validation", label: "validation (held out)"},
    {name: "best_so_far", label: "best so far", dash: true},
  ];
  const jobId = PS.jobIdFromPath();
  const $ = (id) => document.getElementById(id);
  const view = {xAxis: "evaluations", logY: false, offset: 0, total: 0};
  let job = null, curve = null, best = null;

  PS.header("jobs");

  function renderJob() {
    document.title = `polsearch · ${job.name}`;
    $("title").textContent = `${job.name} #${job.id}`;
    $("state").innerHTML = PS.badge(job.state);
    const running = !PS.finished(job);
    $("cancel").classList.toggle("hidden", !(running && PS.mayChange(job.owner)));
    $("cancel").disabled = job.cancel_requested;
    $("cancel-notice").classList.toggle("hidden", !(running && job.cancel_requested));
    const objective = (job.spec.objective || {}).name;
    $("flight").classList.toggle("hidden", objective !== "helicopter-hover");
    $("flight").href = `/jobs/${job.id}/flight`;
    $("error").classList.toggle("hidden", !job.error);
    $("error").textContent = job.error ? `Job ${job.state}: ${job.error}` : "";
    const p = job.progress;
    $("progress").innerHTML = `${PS.progressBar(p.fraction, true)} <span class="muted">${p.fraction === null ? "no countable budget" : (p.fraction * 100).toFixed(1) + " %"}</span>`;
    const facts = [
      ["algorithm", `${PS.esc(job.spec.algorithm.name)} ${PS.esc(JSON.stringify(job.spec.algorithm.params || {}))}`],
      ["objective", PS.esc(objective)],
      ["iterations", p.iterations], ["evaluations", `${p.evaluations}${p.failed_evaluations ? ` (${p.failed_evaluations} failed)` : ""}`],
      ["timesteps", p.timesteps], ["budget", PS.esc(JSON.stringify(job.budget))],
      ["owner", PS.esc(job.owner ?? "–")], ...(job.cancelled_by ? [["cancelled by", PS.esc(job.cancelled_by)]] : []),
      ["created", PS.when(job.created_at)], ["started", PS.when(job.started_at)], ["finished", PS.when(job.finished_at)],
      ["elapsed", `${PS.duration(PS.elapsed(job))} wall clock, ${PS.duration(p.elapsed_s)} in iterations`],
    ];
    if (job.stop_reason) facts.push(["stopped by", PS.esc(JSON.stringify(job.stop_reason))]);
    $("facts").innerHTML = facts.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("");
    $("spec").textContent = JSON.stringify(job.spec, null, 2);
  }

  function renderCurve() {
    if (!curve) return;
    const series = SERIES.map((s) => {
      const data = curve.series[s.name];
      return {name: s.name, label: s.label, dash: s.dash, x: data[view.xAxis], y: data.value};
    });
    PSChart.lines($("curve"), {
      series, hidden: ["best_so_far"], logY: view.logY,
      xLabel: view.xAxis === "evaluations" ? "evaluations" : "wall time (s)", yLabel: "return",
    });
    const drawn = Math.max(...SERIES.map((s) => curve.series[s.name].value.length));
    $("curve-note").textContent = curve.iterations > drawn
      ? `${curve.iterations} iterations, downsampled on the server to ${drawn} points per series (minima and maxima kept).`
      : `${curve.iterations} iterations.`;
  }

  function renderBest() {
    $("copy").disabled = $("download").disabled = !best;
    if (!best) return;
    const rows = best.params.map((v, i) => `<tr><td class="num">${i}</td><td class="num">${PS.num(v, 6)}</td></tr>`).join("");
    $("best").classList.remove("muted");
    $("best").innerHTML = `<dl class="facts"><dt>value</dt><dd id="best-value">${PS.num(best.value, 6)}</dd>
      <dt>iteration</dt><dd>${best.iteration}</dd></dl>
      <div class="scroll" style="max-height:260px;margin-top:.5rem"><table><thead><tr><th class="num">#</th><th class="num">parameter</th></tr></thead>
      <tbody>${rows}</tbody></table></div>`;
  }

  function cell(v) { return `<td class="num">${PS.num(v)}</td>`; }

  function renderIterations(page) {
    view.total = page.total;
    $("iterations").querySelector("tbody").innerHTML = page.items.map((r) => `<tr>
      <td class="num">${r.index}</td><td class="num">${r.evaluations}</td><td class="num">${r.timesteps}</td>
      ${cell(r.best)}${cell(r.mean)}${cell(r.std)}${cell(r.incumbent)}${cell(r.validation)}
      <td class="num">${r.wall_s.toFixed(2)}</td><td class="muted">${PS.esc(JSON.stringify(r.stats || {}))}</td></tr>`).join("")
      || `<tr><td colspan="10" class="muted">No iterations yet.</td></tr>`;
    const last = Math.min(page.offset + page.items.length, page.total);
    $("range").textContent = page.total ? `${page.offset + 1}–${last} of ${page.total}` : "";
    $("first").disabled = $("prev").disabled = page.offset === 0;
    $("next").disabled = $("last").disabled = last >= page.total;
  }

  async function loadIterations() {
    const total = job ? job.progress.iterations : 0;
    if ($("follow").checked) view.offset = Math.max(0, total - PAGE);
    renderIterations(await PS.api(`/v1/jobs/${jobId}/iterations?limit=${PAGE}&offset=${view.offset}`));
  }

  async function refresh() {
    try {
      job = await PS.api(`/v1/jobs/${jobId}`);
      const [c, b] = await Promise.all([
        PS.api(`/v1/jobs/${jobId}/curve?max_points=${CURVE_POINTS}`),
        job.best ? PS.api(`/v1/jobs/${jobId}/best`) : Promise.resolve(null),
        loadIterations(),
      ]);
      curve = c; best = b;
      renderJob(); renderCurve(); renderBest();
      document.body.dataset.loaded = "true";
      return !PS.finished(job);
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
      return error.status !== 404;
    }
  }

  function bestJson() { return JSON.stringify({job_id: jobId, ...best}, null, 2); }

  $("copy").addEventListener("click", async () => {
    try {
      await navigator.clipboard.writeText(bestJson());
    } catch (_) {  // no clipboard permission: copy through a selected text area
      const area = document.createElement("textarea");
      area.value = bestJson();
      document.body.appendChild(area);
      area.select();
      document.execCommand("copy");
      area.remove();
    }
    $("copied").textContent = "copied";
    setTimeout(() => { $("copied").textContent = ""; }, 1500);
  });
  $("download").addEventListener("click", () => {
    const link = document.createElement("a");
    link.href = URL.createObjectURL(new Blob([bestJson()], {type: "application/json"}));
    link.download = `job-${jobId}-best.json`;
    link.click();
    setTimeout(() => URL.revokeObjectURL(link.href), 1000);
  });
  $("cancel").addEventListener("click", async () => {
    $("action-error").classList.add("hidden");
    $("cancel").disabled = true;
    try {
      job = await PS.api(`/v1/jobs/${jobId}/cancel`, {method: "POST"});
      renderJob();
      refresh();
    } catch (error) {
      $("cancel").disabled = false;
      $("action-error").textContent = `Cancel failed: ${PS.explain(error)}`;
      $("action-error").classList.remove("hidden");
    }
  });
  $("x-axis").addEventListener("change", (event) => { view.xAxis = event.target.value; renderCurve(); });
  $("log-y").addEventListener("change", (event) => { view.logY = event.target.checked; renderCurve(); });
  const page = (offset) => { $("follow").checked = false; view.offset = Math.max(0, offset); loadIterations(); };
  $("first").addEventListener("click", () => page(0));
  $("prev").addEventListener("click", () => page(view.offset - PAGE));
  $("next").addEventListener("click", () => page(view.offset + PAGE));
  $("last").addEventListener("click", () => { $("follow").checked = true; loadIterations(); });
  $("follow").addEventListener("change", loadIterations);
  PS.poll(refresh);
})();
