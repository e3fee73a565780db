/* Sign-in page: a key in, the server's session cookie out, then back to the page that asked. */
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  PS.header("signin");

  /** Where to go afterwards: a path of this server only (never another site's address). */
  function next() {
    const target = new URLSearchParams(location.search).get("next") || "/";
    return target.startsWith("/") && !target.startsWith("//") && !target.startsWith("/\\") ? target : "/";
  }

  $("signin").addEventListener("submit", async (event) => {
    event.preventDefault();
    $("error").classList.add("hidden");
    $("submit").disabled = true;
    try {
      const response = await fetch("/v1/session", {
        method: "POST", credentials: "same-origin",
        headers: {"Content-Type": "application/json", Accept: "application/json"},
        body: JSON.stringify({key: $("key").value.trim()}),
      });
      if (response.ok) {
        $("key").value = "";
        location.href = next();
        return;
      }
      const data = await response.json().catch(() => ({}));
      const detail = typeof data.detail === "string" ? data.detail : "the key was refused";
      $("error").textContent = `Sign-in failed: ${detail}`;
    } catch (error) {
      $("error").textContent = `Sign-in failed: ${error.message || error}`;
    }
    $("error").classList.remove("hidden");
    $("submit").disabled = false;
  });
})();
