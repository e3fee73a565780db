/* Studies page: every study with its state and progress, newest first. */
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  PS.header("studies");

  function row(study) {
    const p = study.progress;
    return `<tr data-study-id="${study.id}" data-state="${PS.esc(study.state)}">
      <td class="num">${study.id}</td>
      <td><a href="/studies/${study.id}">${PS.esc(study.name)}</a></td>
      <td>${PS.badge(study.state)}</td>
      <td>${PS.esc((study.spec.objective || {}).name)}</td>
      <td>${study.arms.map(PS.esc).join(", ")}</td>
      <td class="num">${study.seeds.length}</td>
      <td>${PS.progressBar(p.fraction)} <span class="muted">${p.jobs} jobs</span></td>
      <td>${PS.when(study.created_at)}</td>
    </tr>`;
  }

  PS.poll(async () => {
    try {
      const page = await PS.api("/v1/studies?limit=200");
      $("studies").querySelector("tbody").innerHTML = page.items.length ? page.items.map(row).join("")
        : `<tr><td colspan="8" class="muted">No studies yet.</td></tr>`;
      $("error").classList.add("hidden");
      document.body.dataset.loaded = "true";
      return page.items.some((s) => !["succeeded", "failed", "cancelled"].includes(s.state));
    } catch (error) {
      $("error").textContent = PS.explain(error);
      $("error").classList.remove("hidden");
      return true;
    }
  });
})();
