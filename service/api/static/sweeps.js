/* Sweeps page: every sweep with its state and progress per rung, newest first. */
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  PS.header("sweeps");

  function row(sweep) {
    const p = sweep.progress, spec = sweep.spec;
    return `<tr data-sweep-id="${sweep.id}" data-state="${PS.esc(sweep.state)}">
      <td class="num">${sweep.id}</td>
      <td><a href="/sweeps/${sweep.id}">${PS.esc(sweep.name)}</a></td>
      <td>${PS.badge(sweep.state)}</td>
      <td>${PS.esc(spec.base.algorithm.name)} <span class="muted">on ${PS.esc(spec.base.objective.name)}</span></td>
      <td>${PS.esc(spec.searcher.name)}</td>
      <td class="num">${p.started} / ${p.configurations}</td>
      <td>${p.judged.map((n, k) => `${n} at ${PS.num(sweep.budgets[k])}`).join(" · ")}</td>
      <td>${PS.when(sweep.created_at)}</td>
    </tr>`;
  }

  PS.poll(async () => {
    try {
      const page = await PS.api("/v1/sweeps?limit=200");
      $("sweeps").querySelector("tbody").innerHTML = page.items.length ? page.items.map(row).join("")
        : `<tr><td colspan="8" class="muted">No sweeps yet.</td></tr>`;
      $("error").classList.add("hidden");
      document.body.dataset.loaded = "true";
      return page.items.some((s) => s.state === "running");
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
      return true;
    }
  });
})();
