/* Study page: curves per arm with bands, the arms and pairwise tables, the performance profile, the jobs. */
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const studyId = PS.studyIdFromPath();
  const AXIS_LABELS = {evaluations: "evaluations", timesteps: "simulator steps", wall_s: "wall time (s)"};
  const view = {xAxis: "evaluations", logY: false};
  let study = null, results = null;

  PS.header("studies");

  const interval = (pair) => pair ? `[${PS.num(pair[0])}, ${PS.num(pair[1])}]` : "–";

  function renderStudy() {
    document.title = `polsearch · ${study.name}`;
    $("title").textContent = `${study.name} #${study.id}`;
    $("state").innerHTML = PS.badge(study.state);
    $("cancel").classList.toggle("hidden", ["succeeded", "failed", "cancelled"].includes(study.state) ||
                                           !PS.mayChange(study.owner));
    const p = study.progress, spec = study.spec;
    $("progress").innerHTML = `${PS.progressBar(p.fraction, true)} <span class="muted">${
      Object.entries(p.states).map(([state, n]) => `${n} ${PS.esc(state)}`).join(", ")}</span>`;
    const facts = [
      ["objective", `${PS.esc(spec.objective.name)} ${PS.esc(JSON.stringify(spec.objective.params || {}))}`],
      ["seeds", PS.esc(study.seeds.join(", "))], ["budget", PS.esc(JSON.stringify(spec.budget))],
      ["scenarios", `${spec.pegasus.scenarios} training per seed, ${spec.pegasus.validation ?
        `${spec.pegasus.validation} held out (common to every job)` : "none held out (arms compared on incumbents)"}`],
      ["target", spec.target === null ? "–" : PS.num(spec.target)], ["owner", PS.esc(study.owner ?? "–")],
      ["created", PS.when(study.created_at)],
    ];
    $("facts").innerHTML = facts.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("");
    $("jobs").querySelector("tbody").innerHTML = study.jobs.map((job) => `<tr data-job-id="${job.id}">
      <td class="num"><a href="/jobs/${job.id}">${job.id}</a></td><td>${PS.esc(job.arm)}</td>
      <td class="num">${job.seed}</td><td>${PS.badge(job.state)}</td>
      <td>${PS.progressBar(job.progress.fraction)}</td><td class="num">${PS.num(job.best_value)}</td></tr>`).join("");
  }

  function renderCurves() {
    const series = results.arms.map((arm) => {
      const band = results.curves[arm.name][view.xAxis];
      return {name: arm.name, x: band.x, y: band.median, low: band.low, high: band.high};
    });
    PSChart.lines($("curves"), {series, logY: view.logY, xLabel: AXIS_LABELS[view.xAxis],
                                yLabel: `${results.compared_on} value`});
  }

  function renderTables() {
    $("arms").querySelector("tbody").innerHTML = results.arms.map((arm) => `<tr data-arm="${PS.esc(arm.name)}">
      <td>${PS.esc(arm.name)}</td><td>${PS.esc(arm.algorithm.name)} <span class="muted">${
        PS.esc(JSON.stringify(arm.algorithm.params || {}))}</span></td>
      <td class="num">${arm.n}</td><td class="num">${PS.num(arm.mean)}</td><td>${interval(arm.mean_interval)}</td>
      <td class="num">${PS.num(arm.iqm)}</td><td>${interval(arm.iqm_interval)}</td><td class="num">${PS.num(arm.median)}</td>
      <td>${arm.reached_target === null ? "–" : `${arm.reached_target} of ${arm.runs.length}`}</td>
      <td class="num">${PS.num(arm.evaluations_to_target_median)}</td></tr>`).join("");
    $("arms-note").textContent = `Final ${results.compared_on} value of each run; intervals: percentile bootstrap over seeds, ` +
      `${results.bootstrap.resamples} resamples, seed ${results.bootstrap.seed}.`;
    $("pairs").querySelector("tbody").innerHTML = results.pairs.length ? results.pairs.map((p) => `<tr>
      <td>${PS.esc(p.a)}</td><td>${PS.esc(p.b)}</td><td class="num">${p.seeds}</td>
      <td class="num">${PS.num(p.mean_difference)}</td><td>${interval(p.difference_interval)}</td>
      <td class="num">${p.wins === null ? "–" : Math.round(100 * p.wins) + " %"}</td>
      <td class="num">${PS.num(p.probability_of_improvement)}</td><td>${interval(p.probability_interval)}</td></tr>`).join("")
      : `<tr><td colspan="8" class="muted">One arm: nothing to compare.</td></tr>`;
  }

  function renderProfile() {
    const finals = results.arms.flatMap((arm) => arm.runs.map((r) => r.final).filter((v) => v !== null));
    if (!finals.length) { PSChart.lines($("profile"), {series: [], xLabel: "threshold", yLabel: "share of runs"}); return; }
    const lo = Math.min(...finals), hi = Math.max(...finals), span = (hi - lo) || 1;
    const thresholds = Array.from({length: 201}, (_, i) => lo - 0.05 * span + i * 1.1 * span / 200);
    const series = results.arms.map((arm) => {
      const values = arm.runs.map((r) => r.final).filter((v) => v !== null);
      const share = (t) => values.length ? values.filter((v) => v > t).length / values.length : null;
      return {name: arm.name, x: thresholds, y: thresholds.map(share)};
    });
    PSChart.lines($("profile"), {series, xLabel: `threshold on the final ${results.compared_on} value`, yLabel: "share of runs",
                                height: 260});
  }

  $("x-axis").addEventListener("change", () => { view.xAxis = $("x-axis").value; renderCurves(); });
  $("log-y").addEventListener("change", () => { view.logY = $("log-y").checked; renderCurves(); });
  $("cancel").addEventListener("click", async () => {
    try {
      study = await PS.api(`/v1/studies/${studyId}/cancel`, {method: "POST"});
      renderStudy();
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
    }
  });

  PS.poll(async () => {
    try {
      [study, results] = await Promise.all([PS.api(`/v1/studies/${studyId}`), PS.api(`/v1/studies/${studyId}/results`)]);
      renderStudy();
      renderCurves();
      renderTables();
      renderProfile();
      $("error").classList.add("hidden");
      document.body.dataset.loaded = "true";
      return !["succeeded", "failed", "cancelled"].includes(study.state);
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
      document.body.dataset.loaded = "true";
      return error.status !== 404;
    }
  });
})();
