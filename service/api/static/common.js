/* Shared helpers of the dashboard pages: API calls (with the sign-in's CSRF token), formatting, the header. */
"use strict";

const PS = (() => {
  const POLL_MS = 2000;

  class ApiError extends Error {
    constructor(status, detail) {
      super(typeof detail === "string" ? detail : JSON.stringify(detail));
      this.status = status;
      this.detail = detail;
    }
  }

  /* Who is signed in (GET /v1/session): whether the server asks for a key at all, the name, role and the
     session's CSRF token. The session itself is an HttpOnly cookie that no script here can read. */
  let identity = null;
  const identityLoaded = fetch("/v1/session", {headers: {Accept: "application/json"}})
    .then((response) => response.ok ? response.json() : null)
    .catch(() => null)
    .then((data) => { identity = data; return data; });

  /** The sign-in page, coming back here afterwards. */
  function signIn() {
    location.href = `/signin?next=${encodeURIComponent(location.pathname + location.search)}`;
  }

  /** Whether the signed-in caller may cancel what `owner` owns: an admin, or a submit key that owns it. */
  function mayChange(owner) {
    if (!identity) return false;
    if (!identity.auth_required || identity.role === "admin") return true;
    return identity.role === "submit" && owner !== null && owner !== undefined && owner === identity.name;
  }

  /** fetch() of an API path as JSON; changes carry the session's CSRF token; a read refused for want of a
   *  sign-in (protected reads) goes to the sign-in page. */
  async function api(path, {method = "GET", body} = {}) {
    await identityLoaded;
    const headers = {Accept: "application/json"};
    if (method !== "GET" && identity && identity.csrf_token) headers["X-CSRF-Token"] = identity.csrf_token;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    const response = await fetch(path, {method, headers, credentials: "same-origin",
                                        body: body === undefined ? undefined : JSON.stringify(body)});
    const text = await response.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
    if (response.status === 401 && method === "GET" && identity && identity.protect_reads) signIn();
    if (!response.ok) throw new ApiError(response.status, (data && data.detail) || text || response.statusText);
    return data;
  }

  /** A readable message for a failed call (401 says where to sign in). */
  function explain(error) {
    if (error.status === 401) return "This needs a sign-in with an API key: use “Sign in” at the top right.";
    if (Array.isArray(error.detail)) return error.detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("\n");
    return error.message || String(error);
  }

  function esc(text) {
    return String(text ?? "").replace(/[&<>"']/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"})[c]);
  }

  function num(value, digits = 4) {
    if (value === null || value === undefined || !isFinite(value)) return "–";
    const a = Math.abs(value);
    if (a !== 0 && (a >= 1e6 || a < 1e-3)) return value.toExponential(digits - 1);
    return String(Number(value.toPrecision(digits + 2)));
  }

  function duration(seconds) {
    if (seconds === null || seconds === undefined || !isFinite(seconds)) return "–";
    if (seconds < 60) return `${seconds.toFixed(seconds < 10 ? 1 : 0)} s`;
    const s = Math.round(seconds), h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60);
    return h ? `${h} h ${String(m).padStart(2, "0")} min` : `${m} min ${String(s % 60).padStart(2, "0")} s`;
  }

  function when(iso) {
    if (!iso) return "–";
    const d = new Date(iso);
    return d.toLocaleString(undefined, {year: "numeric", month: "2-digit", day: "2-digit",
                                        hour: "2-digit", minute: "2-digit", second: "2-digit"});
  }

  /** Wall-clock time since the job started (to its end when finished). */
  function elapsed(job) {
    if (!job.started_at) return null;
    const end = job.finished_at ? new Date(job.finished_at) : new Date();
    return Math.max(0, (end - new Date(job.started_at)) / 1000);
  }

  const FINISHED = ["succeeded", "failed", "cancelled"];
  function finished(job) { return FINISHED.includes(job.state); }

  function badge(state) { return `<span class="badge ${esc(state)}" data-state="${esc(state)}">${esc(state)}</span>`; }

  function progressBar(fraction, wide = false) {
    const cls = `progress${wide ? " wide" : ""}${fraction === null || fraction === undefined ? " indeterminate" : ""}`;
    const pct = fraction === null || fraction === undefined ? 0 : Math.round(fraction * 1000) / 10;
    return `<span class="${cls}" role="progressbar" aria-valuenow="${pct}" aria-valuemin="0" aria-valuemax="100"><span style="width:${pct}%"></span></span>`;
  }

  /** The header: navigation, and who is signed in (with sign-out) or a sign-in link. */
  function header(active) {
    const el = document.createElement("header");
    el.innerHTML = `<a class="brand" href="/">polsearch</a>
      <nav><a href="/" class="${active === "jobs" ? "active" : ""}">Jobs</a>
           <a href="/studies" class="${active === "studies" ? "active" : ""}">Studies</a>
           <a href="/sweeps" class="${active === "sweeps" ? "active" : ""}">Sweeps</a>
           <a href="/compare" class="${active === "compare" ? "active" : ""}">Compare</a>
           <a href="/docs">API</a></nav>
      <span class="identity" id="identity"></span>`;
    document.body.prepend(el);
    identityLoaded.then(() => {
      const slot = el.querySelector("#identity");
      if (!identity || !identity.auth_required) return;
      if (identity.via === "session") {
        slot.innerHTML = `<span id="signed-in">${esc(identity.name)} (${esc(identity.role)})</span>
          <button id="sign-out" type="button">Sign out</button>`;
        slot.querySelector("#sign-out").addEventListener("click", async () => {
          try { await api("/v1/session", {method: "DELETE"}); } finally { location.reload(); }
        });
      } else if (active !== "signin") {
        slot.innerHTML = `<a id="sign-in" href="/signin?next=${encodeURIComponent(location.pathname + location.search)}">Sign in</a>`;
      }
    });
  }

  /** Call `step` now and then every POLL_MS while it returns true (paused while the tab is hidden). */
  function poll(step) {
    let paused = false;
    identityLoaded.then(() => tick());
    async function tick() {
      if (document.hidden) { paused = true; return; }
      let again = true;
      try { again = await step(); } catch (error) { console.error(error); }
      if (again) setTimeout(tick, POLL_MS);
    }
    document.addEventListener("visibilitychange", () => {
      if (!document.hidden && paused) { paused = false; tick(); }
    });
  }

  /** The job id in a path like /jobs/12 or /jobs/12/flight. */
  function jobIdFromPath() {
    const match = location.pathname.match(/\/jobs\/(\d+)/);
    return match ? Number(match[1]) : null;
  }

  /** The study id in a path like /studies/3. */
  function studyIdFromPath() {
    const match = location.pathname.match(/\/studies\/(\d+)/);
    return match ? Number(match[1]) : null;
  }

  return {api, explain, mayChange, signIn, esc, num, duration, when, elapsed, finished, badge, progressBar, header, poll,
          jobIdFromPath, studyIdFromPath};
})();
