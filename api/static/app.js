// The operator page: live status over server-sent events (polling as a fallback), prompts with
// their forms, and the pause/resume/stop controls. Plain JS, no build step, no network beyond
// this server. All text from the server goes in with textContent, never as HTML.
"use strict";

(() => {
  const API = "/api/v1/collector";
  const TOKEN_KEY = "ssvtp.operatorToken";
  const POLL_MS = 2000;
  const MAX_LOG = 300;
  // event kinds the collector emits; EventSource only delivers named events we listen for
  const EVENT_KINDS = ["state", "sample", "skip", "round", "prompt", "fault", "info", "upload", "warning", "error"];

  const $ = (id) => document.getElementById(id);

  let status = null;
  let lastSeq = 0;
  let startedUnix = null;
  let shownSample = null;
  let coverageKey = null;
  let promptId = null;
  let source = null;
  let pollTimer = null;

  // --- token -----------------------------------------------------------------------------

  const tokenInputs = [$("token"), $("prompt-token")];
  function getToken() {
    return (localStorage.getItem(TOKEN_KEY) || "").trim();
  }
  function setToken(value) {
    localStorage.setItem(TOKEN_KEY, value.trim());
    for (const input of tokenInputs) if (input.value !== value) input.value = value;
  }
  for (const input of tokenInputs) {
    input.value = getToken();
    input.addEventListener("input", () => setToken(input.value));
  }

  // --- formatting ------------------------------------------------------------------------

  function duration(seconds) {
    if (seconds == null || !isFinite(seconds)) return "—";
    const s = Math.max(0, Math.round(seconds));
    const h = Math.floor(s / 3600);
    const m = Math.floor((s % 3600) / 60);
    if (h > 0) return `${h} h ${m} min`;
    if (m > 0) return `${m} min ${s % 60} s`;
    return `${s} s`;
  }
  function clock(unix) {
    return new Date(unix * 1000).toLocaleTimeString([], { hour12: false });
  }
  function setResult(el, text, ok) {
    el.textContent = text;
    el.className = "result " + (ok ? "ok" : "bad");
  }
  function fillList(ol, items) {
    ol.replaceChildren(...items.map((text) => {
      const li = document.createElement("li");
      li.textContent = text;
      return li;
    }));
  }

  // --- rendering -------------------------------------------------------------------------

  function render(s) {
    if (startedUnix !== null && s.started_unix !== startedUnix) {
      // the collector restarted: its event numbering starts again
      lastSeq = 0;
      $("events").replaceChildren();
    }
    startedUnix = s.started_unix;
    status = s;

    const badge = $("state");
    badge.textContent = s.state.replace("_", " ");
    badge.className = "badge state-" + s.state;
    badge.dataset.state = s.state;
    document.title = (s.prompt ? "⚠ " : "") + `${s.state.replace("_", " ")} · SSVTP collector`;
    $("rig").textContent = `rig ${s.rig} (${s.clock} clock)`;

    const pct = s.target > 0 ? Math.min(100, (100 * s.acknowledged) / s.target) : 0;
    const bar = $("progress");
    bar.setAttribute("aria-valuenow", String(s.acknowledged));
    bar.setAttribute("aria-valuemax", String(s.target));
    $("progress-fill").style.width = pct.toFixed(2) + "%";
    $("progress-text").textContent = `${s.acknowledged} / ${s.target}`;
    $("progress-pct").textContent = `(${pct.toFixed(1)} %)`;
    $("rate").textContent = s.rate_per_min == null ? "—" : `${s.rate_per_min.toFixed(1)} pairs/min`;
    $("eta").textContent = duration(s.eta_s);
    $("skipped").textContent = String(s.skipped);
    $("shards").textContent = String(s.shards);

    const r = s.round;
    $("round").textContent = r
      ? `Round ${r.index}: ${r.points_done} of ${r.points_total} points done, ` +
        `${r.points_skipped} skipped${r.description ? " · " + r.description : ""}`
      : "No round yet.";

    renderPrompt(s.prompt);
    renderControls(s.state);
    renderUpload(s.upload);

    if (s.latest_sample_id && s.latest_sample_id !== shownSample) {
      shownSample = s.latest_sample_id;
      $("sample-id").textContent = shownSample;
      refreshImage("camera", `${API}/thumbnails/camera.png?s=${encodeURIComponent(shownSample)}`);
      refreshImage("tactile", `${API}/thumbnails/tactile.png?s=${encodeURIComponent(shownSample)}`);
    }
    const key = [r ? r.index : "-", r ? r.points_done : 0, r ? r.points_skipped : 0, s.latest_sample_id].join("/");
    if (key !== coverageKey) {
      coverageKey = key;
      refreshImage("coverage", `${API}/coverage.png?k=${encodeURIComponent(key)}`);
    }
  }

  function refreshImage(name, url) {
    const img = $(name + "-img");
    const none = $(name + "-none");
    // load off-screen first so a 404 (nothing yet) keeps the placeholder, not a broken icon
    const probe = new Image();
    probe.onload = () => {
      img.src = probe.src;
      img.hidden = false;
      none.hidden = true;
    };
    probe.onerror = () => {
      img.hidden = true;
      none.hidden = false;
    };
    probe.src = url;
  }

  function renderPrompt(p) {
    const isFault = p && p.kind === "fault";
    const isReset = p && !isFault;
    $("prompt").hidden = !isReset;
    $("fault-banner").hidden = !isFault;
    const newPrompt = (p ? p.id : null) !== promptId;
    promptId = p ? p.id : null;
    if (!p || !newPrompt) return;
    if (isFault) {
      $("fault-title").textContent = p.title;
      $("fault-message").textContent = p.message;
      $("fault-code").textContent = p.fault_code ? `fault code: ${p.fault_code}` : "";
      fillList($("fault-steps"), p.steps);
      $("fault-result").textContent = "";
    } else {
      $("prompt-title").textContent = p.title;
      $("prompt-message").textContent = p.message;
      fillList($("prompt-steps"), p.steps);
      $("description").required = !!p.needs_description;
      $("description").value = "";
      $("objects").value = "";
      $("prompt-result").textContent = "";
    }
  }

  function megabytes(n) {
    return n >= 1e9 ? `${(n / 1e9).toFixed(2)} GB` : `${(n / 1e6).toFixed(1)} MB`;
  }

  // the background copy of finished shards to the lab's object store: its backlog and errors
  function renderUpload(u) {
    $("upload").hidden = !u;
    if (!u) return;
    $("upload-pending").textContent = String(u.pending);
    $("upload-bytes").textContent = u.pending ? `(${megabytes(u.pending_bytes)})` : "";
    const retry = u.state === "retrying" && u.retry_unix ? `, next try ${clock(u.retry_unix)}` : "";
    $("upload-state").textContent = u.state + retry;
    $("upload-done").textContent = String(u.uploaded);
    $("upload-target").textContent = u.target;
    const error = $("upload-error");
    error.hidden = !u.last_error;
    error.textContent = u.last_error || "";
  }

  function renderControls(state) {
    const over = state === "done" || state === "stopping";
    $("pause").disabled = over || state === "paused";
    $("resume").disabled = over || state !== "paused";
    $("stop").disabled = over;
  }

  function addEvent(e) {
    if (e.seq <= lastSeq) return; // already shown (reconnect or poll overlap)
    lastSeq = e.seq;
    const li = document.createElement("li");
    li.dataset.seq = String(e.seq);
    const time = document.createElement("time");
    time.textContent = clock(e.unix);
    const kind = document.createElement("span");
    kind.className = "kind kind-" + e.kind;
    kind.textContent = e.kind;
    const msg = document.createElement("span");
    msg.textContent = e.message;
    li.append(time, kind, msg);
    const log = $("events");
    log.prepend(li); // newest first
    while (log.children.length > MAX_LOG) log.lastElementChild.remove();
  }

  // --- live updates ----------------------------------------------------------------------

  function setConnection(mode) {
    const el = $("connection");
    el.textContent = { live: "live", polling: "polling every 2 s", offline: "offline" }[mode];
    el.className = "conn conn-" + mode;
  }

  async function poll() {
    try {
      const [s, events] = await Promise.all([
        fetch(`${API}/status`, { cache: "no-store" }).then((r) => r.json()),
        fetch(`${API}/events?after=${lastSeq}`, { cache: "no-store" }).then((r) => r.json()),
      ]);
      render(s);
      for (const e of events) addEvent(e);
      if (!source || source.readyState !== EventSource.OPEN) setConnection("polling");
    } catch (err) {
      setConnection("offline");
    }
  }
  function startPolling() {
    if (pollTimer === null) {
      pollTimer = setInterval(poll, POLL_MS);
      poll();
    }
  }
  function stopPolling() {
    if (pollTimer !== null) {
      clearInterval(pollTimer);
      pollTimer = null;
    }
  }

  function connect() {
    if (!("EventSource" in window)) {
      startPolling();
      return;
    }
    source = new EventSource(`${API}/events/stream`);
    source.onopen = () => {
      stopPolling();
      setConnection("live");
    };
    // the browser reconnects by itself (sending Last-Event-ID); poll until it is back
    source.onerror = () => startPolling();
    source.addEventListener("status", (m) => render(JSON.parse(m.data)));
    const onEvent = (m) => addEvent(JSON.parse(m.data));
    for (const kind of EVENT_KINDS) source.addEventListener(kind, onEvent);
    source.addEventListener("message", onEvent);
  }

  // --- commands --------------------------------------------------------------------------

  async function send(path, body) {
    const headers = { "Content-Type": "application/json" };
    const token = getToken();
    if (token) headers.Authorization = "Bearer " + token;
    let response;
    try {
      response = await fetch(API + path, { method: "POST", headers, body: JSON.stringify(body || {}) });
    } catch (err) {
      return { ok: false, text: "Not sent: the collector cannot be reached." };
    }
    let data = {};
    try {
      data = await response.json();
    } catch (err) {
      /* a body that is not JSON: fall through to the status code */
    }
    if (response.status === 202) return { ok: true, text: "" };
    if (response.status === 401) {
      return {
        ok: false,
        text: "Refused: the operator token is missing or wrong. It is in DATA_DIR/operator_token " +
          "on the collector machine; paste it into the token field.",
      };
    }
    if (response.status === 422) return { ok: false, text: "Not accepted: " + (data.summary || "invalid input") };
    if (response.status === 404) return { ok: false, text: "Not accepted: " + (data.detail || "not found") };
    return { ok: false, text: `Failed (HTTP ${response.status}): ${data.detail || response.statusText}` };
  }

  $("prompt-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    if (!promptId) return;
    const body = {};
    const description = $("description").value.trim();
    if (description) body.description = description;
    const objects = $("objects").value.trim();
    if (objects) body.objects = Number(objects);
    const button = $("prompt-confirm");
    button.disabled = true;
    const result = await send(`/prompts/${encodeURIComponent(promptId)}/confirm`, body);
    button.disabled = false;
    setResult($("prompt-result"), result.ok ? "Confirmed: collection goes on." : result.text, result.ok);
  });

  $("fault-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    if (!promptId) return;
    const result = await send(`/prompts/${encodeURIComponent(promptId)}/confirm`, {});
    setResult($("fault-result"), result.ok ? "Confirmed: the collector will retry." : result.text, result.ok);
  });

  async function control(name) {
    const result = await send("/" + name);
    setResult($("control-result"), result.ok ? `${name}: sent.` : result.text, result.ok);
  }
  $("pause").addEventListener("click", () => control("pause"));
  $("resume").addEventListener("click", () => control("resume"));

  // stopping ends the night's run, so it takes a second tap (no modal dialogs on phones)
  let stopArmed = null;
  $("stop").addEventListener("click", () => {
    const button = $("stop");
    if (stopArmed === null) {
      button.textContent = "Tap again to stop";
      button.classList.add("armed");
      stopArmed = setTimeout(() => {
        stopArmed = null;
        button.textContent = "Stop";
        button.classList.remove("armed");
      }, 4000);
      return;
    }
    clearTimeout(stopArmed);
    stopArmed = null;
    button.textContent = "Stop";
    button.classList.remove("armed");
    control("stop");
  });

  poll(); // show something at once, before the stream's first status arrives
  connect();
})();
