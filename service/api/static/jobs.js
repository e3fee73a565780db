/* Jobs page: the table of jobs, filtered by state, paged, refreshed by polling. */
"use strict";

(() => {
  const PAGE = 50;
  const STATES = ["queued", "running", "succeeded", "failed", "cancelled"];
  const params = new URLSearchParams(location.search);
  const view = {state: params.get("state") || "", offset: Number(params.get("offset")) || 0};
  const selected = new Set();
  const $ = (id) => document.getElementById(id);

  PS.header("jobs");

  function remember() {
    const query = new URLSearchParams();
    if (view.state) query.set("state", view.state);
    if (view.offset) query.set("offset", view.offset);
    history.replaceState(null, "", query.toString() ? `/?${query}` : "/");
  }

  function renderFilters(summary) {
    const buttons = [["", "all", summary.total], ...STATES.map((s) => [s, s, summary.states[s] || 0])];
    $("filters").innerHTML = buttons.map(([state, label, n]) =>
      `<button data-state="${state}" class="${view.state === state ? "active" : ""}">${label} <span class="muted">${n}</span></button>`).join("");
    for (const button of $("filters").querySelectorAll("button")) {
      button.addEventListener("click", () => { view.state = button.dataset.state; view.offset = 0; remember(); refresh(); });
    }
  }

  function row(job) {
    const spec = job.spec || {};
    const fraction = job.progress.fraction;
    const progress = `${PS.progressBar(fraction)} <span class="muted">${fraction === null ? "" : Math.round(fraction * 100) + "% · "}${job.progress.evaluations} evals</span>`;
    return `<tr data-job-id="${job.id}" data-state="${PS.esc(job.state)}">
      <td><input type="checkbox" data-select="${job.id}" ${selected.has(job.id) ? "checked" : ""}></td>
      <td class="num">${job.id}</td>
      <td><a href="/jobs/${job.id}">${PS.esc(job.name)}</a>${job.study === null || job.study === undefined ? "" :
        ` <a class="study-link muted" data-study="${job.study}" href="/studies/${job.study}">study #${job.study}</a>`}</td>
      <td>${PS.badge(job.state)}</td>
      <td>${PS.esc((spec.algorithm || {}).name)}</td>
      <td>${PS.esc((spec.objective || {}).name)}</td>
      <td>${progress}</td>
      <td class="num">${job.best ? PS.num(job.best.value) : "–"}</td>
      <td>${PS.esc(job.owner ?? "–")}</td>
      <td>${PS.when(job.started_at)}</td>
      <td class="num">${PS.duration(PS.elapsed(job))}</td>
    </tr>`;
  }

  function renderTable(page) {
    const body = $("jobs").querySelector("tbody");
    body.innerHTML = page.items.length ? page.items.map(row).join("")
      : `<tr><td colspan="11" class="muted">No ${view.state ? PS.esc(view.state) + " " : ""}jobs.</td></tr>`;
    for (const box of body.querySelectorAll("input[data-select]")) {
      box.addEventListener("change", () => {
        const id = Number(box.dataset.select);
        if (box.checked) selected.add(id); else selected.delete(id);
        renderSelection();
      });
    }
    const last = Math.min(page.offset + page.items.length, page.total);
    $("range").textContent = page.total ? `${page.offset + 1}–${last} of ${page.total}` : "";
    $("prev").disabled = page.offset === 0;
    $("next").disabled = last >= page.total;
  }

  function renderSelection() {
    $("compare").disabled = selected.size < 1;
    $("selection").textContent = selected.size ? `${selected.size} selected` : "select jobs to compare their curves";
  }

  async function refresh() {
    const query = new URLSearchParams({limit: PAGE, offset: view.offset});
    if (view.state) query.set("state", view.state);
    try {
      const [summary, page] = await Promise.all([PS.api("/v1/dashboard/summary"), PS.api(`/v1/jobs?${query}`)]);
      renderFilters(summary);
      renderTable(page);
      $("error").classList.add("hidden");
      $("updated").textContent = `updated ${new Date().toLocaleTimeString()}`;
      document.body.dataset.loaded = "true";
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
    }
    return true;
  }

  $("prev").addEventListener("click", () => { view.offset = Math.max(0, view.offset - PAGE); remember(); refresh(); });
  $("next").addEventListener("click", () => { view.offset += PAGE; remember(); refresh(); });
  $("compare").addEventListener("click", () => { location.href = `/compare?ids=${[...selected].sort((a, b) => a - b).join(",")}`; });
  renderSelection();
  PS.poll(refresh);
})();
