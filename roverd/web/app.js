// roverd phone remote: websocket client, hold-to-drive, live view with regions, counters.
"use strict";

(function () {
  const VERSION = 1;
  const REPEAT_MS = 100; // the server's hold timeout is ~300 ms: three repeats may be lost
  const PING_MS = 2000;
  const FRAME_W = 640;
  const FRAME_H = 480;
  const MODE_LABELS = {
    idle: "Idle", train_vision: "Train Vision", training: "Training",
    autonomous: "Autonomous", estop: "E-STOP",
  };
  const CMD_NAMES = ["F", "L", "R"];

  const $ = (id) => document.getElementById(id);
  const body = document.body;
  const view = $("view");
  const ctx = view.getContext("2d");

  // The token travels in the query once; the server sets a cookie, so drop it from the address bar.
  const params = new URLSearchParams(location.search);
  const token = params.get("token");
  if (token && history.replaceState) history.replaceState(null, "", location.pathname);

  let ws = null;
  let retryMs = 500;
  let reconnectTimer = null;
  let status = {};
  let role = "watcher";
  let hasDriver = false;
  let claimedOnce = false;
  let expectFrame = false;
  let bitmap = null;
  let held = null;        // the command being held: "F" | "L" | "R" | null
  let heldBy = null;      // the pointer id or "key:<code>" holding it
  let repeatTimer = null;
  let pingTimer = null;
  let pingId = 0;
  let frames = 0;
  let fpsSince = performance.now();

  // ------------------------------------------------------------------ connection

  function wsUrl() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const query = token ? "?token=" + encodeURIComponent(token) : "";
    return scheme + "://" + location.host + "/ws" + query;
  }

  function setConn(state, text) {
    body.dataset.conn = state;
    const el = $("conn");
    el.dataset.state = state;
    el.textContent = text;
    const controls = document.querySelectorAll("button.drive, button.mode, #btn-reset, #btn-claim");
    controls.forEach((b) => { b.disabled = state !== "open"; });
    if (state !== "open") showBanner("Disconnected from the rover — " + text);
    else hideBanner();
    updateRole();
  }

  function connect() {
    clearTimeout(reconnectTimer);
    setConn("connecting", "connecting…");
    let socket;
    try {
      socket = new WebSocket(wsUrl());
    } catch (err) {
      scheduleReconnect();
      return;
    }
    socket.binaryType = "blob";
    ws = socket;
    socket.onopen = () => {
      retryMs = 500;
      claimedOnce = false;
      setConn("open", "connected");
      clearInterval(pingTimer);
      pingTimer = setInterval(() => send({ type: "ping", id: ++pingId }), PING_MS);
    };
    socket.onmessage = (ev) => onMessage(ev.data);
    socket.onclose = () => {
      if (ws !== socket) return;
      ws = null;
      clearInterval(pingTimer);
      stopHold(false);
      scheduleReconnect();
    };
    socket.onerror = () => { /* onclose follows */ };
  }

  function scheduleReconnect() {
    const secs = Math.round(retryMs / 100) / 10;
    setConn("closed", "reconnecting in " + secs + " s");
    reconnectTimer = setTimeout(connect, retryMs);
    retryMs = Math.min(retryMs * 2, 5000);
  }

  function send(message) {
    if (!ws || ws.readyState !== WebSocket.OPEN) return false;
    message.v = VERSION;
    ws.send(JSON.stringify(message));
    return true;
  }

  function onMessage(data) {
    if (typeof data !== "string") {
      if (expectFrame) {
        expectFrame = false;
        showFrame(data);
      }
      return;
    }
    let msg;
    try { msg = JSON.parse(data); } catch (err) { return; }
    switch (msg.type) {
      case "status":
        status = msg.status || {};
        role = msg.role;
        hasDriver = msg.has_driver;
        body.dataset.clients = String(msg.clients);
        if (role === "watcher" && !hasDriver && !claimedOnce) {
          claimedOnce = true; // nobody drives: take the wheel once, then leave it to the operator
          send({ type: "claim" });
        }
        render();
        break;
      case "role":
        role = msg.role;
        if (role !== "driver") stopHold(false);
        updateRole(msg.reason);
        break;
      case "frame":
        expectFrame = true;
        break;
      case "error":
        if (msg.field !== "(rate)") console.warn("roverd refused a message:", msg.field, msg.message);
        break;
      default:
        break;
    }
  }

  // ------------------------------------------------------------------ live view

  function showFrame(blob) {
    frames += 1;
    const now = performance.now();
    if (now - fpsSince > 1000) {
      if (!(status.camera || {}).stale) {
        $("fps").textContent = "view " + (frames * 1000 / (now - fpsSince)).toFixed(0) + " fps";
      }
      frames = 0;
      fpsSince = now;
    }
    if (!window.createImageBitmap) return;
    createImageBitmap(blob).then((bmp) => {
      if (bitmap && bitmap.close) bitmap.close();
      bitmap = bmp;
      drawView();
    }).catch(() => {});
  }

  function drawView() {
    const w = view.width, h = view.height;
    if (bitmap) ctx.drawImage(bitmap, 0, 0, w, h);
    else {
      ctx.fillStyle = "#0c0f13";
      ctx.fillRect(0, 0, w, h);
      ctx.fillStyle = "#5b6672";
      ctx.font = "22px system-ui, sans-serif";
      ctx.textAlign = "center";
      ctx.fillText("waiting for the camera…", w / 2, h / 2);
    }
    const sx = w / FRAME_W, sy = h / FRAME_H;
    const regions = Array.isArray(status.regions) ? status.regions : [];
    ctx.lineWidth = 3;
    ctx.strokeStyle = "rgba(255, 214, 10, 0.95)";
    ctx.fillStyle = "rgba(255, 214, 10, 0.10)";
    for (const r of regions) {
      if (!Array.isArray(r) || r.length !== 4) continue;
      const [x0, y0, x1, y1] = r;
      ctx.fillRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
      ctx.strokeRect(x0 * sx + 1.5, y0 * sy + 1.5, (x1 - x0) * sx - 3, (y1 - y0) * sy - 3);
    }
    const box = status.sample_box;
    if (Array.isArray(box) && box.length === 4) {
      const [x0, y0, x1, y1] = box;
      ctx.lineWidth = 3;
      ctx.setLineDash([8, 5]);
      ctx.strokeStyle = "rgba(63, 167, 255, 1)";
      ctx.strokeRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
      ctx.setLineDash([]);
    }
  }

  function drawFitness(history) {
    const c = $("fitness");
    const dpr = window.devicePixelRatio || 1;
    const cw = Math.max(1, Math.round(c.clientWidth * dpr));
    const ch = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== cw || c.height !== ch) { c.width = cw; c.height = ch; }
    const g = c.getContext("2d");
    g.clearRect(0, 0, cw, ch);
    const values = (history || []).filter((v) => typeof v === "number" && isFinite(v));
    if (values.length < 2) {
      g.fillStyle = "#5b6672";
      g.font = Math.round(12 * dpr) + "px system-ui, sans-serif";
      g.fillText("best fitness appears here during evolution", 4 * dpr, ch / 2 + 4 * dpr);
      return;
    }
    let lo = Math.min(...values), hi = Math.max(...values);
    if (hi - lo < 1e-6) { lo -= 0.05; hi += 0.05; }
    const pad = 4 * dpr;
    g.strokeStyle = "#2c333d";
    g.lineWidth = 1;
    g.beginPath(); g.moveTo(0, ch - 0.5); g.lineTo(cw, ch - 0.5); g.stroke();
    g.strokeStyle = "#2fbf71";
    g.lineWidth = 2 * dpr;
    g.beginPath();
    values.forEach((v, i) => {
      const x = pad + (cw - 2 * pad) * i / (values.length - 1);
      const y = ch - pad - (ch - 2 * pad) * (v - lo) / (hi - lo); // minimised: falls as it improves
      if (i === 0) g.moveTo(x, y); else g.lineTo(x, y);
    });
    g.stroke();
  }

  // ------------------------------------------------------------------ status

  function num(v, d) { return typeof v === "number" && isFinite(v) ? v : d; }

  function render() {
    const mode = status.mode || "idle";
    const estop = !!status.estop;
    body.dataset.mode = mode;
    body.dataset.estop = String(estop);
    $("mode-tag").textContent = MODE_LABELS[mode] || mode;
    document.querySelectorAll("button.mode").forEach((b) => {
      b.setAttribute("aria-pressed", String(b.dataset.mode === mode));
    });
    const e = $("estop");
    e.classList.toggle("hidden", !estop);
    e.dataset.estop = String(estop);
    $("btn-stop").textContent = estop ? "STOPPED" : "STOP";

    const road = num(status.road, 0), roadCap = num(status.road_capacity, 30);
    $("road").textContent = road + "/" + roadCap;
    const meter = $("road-meter");
    meter.max = roadCap; meter.value = road;

    const cases = status.cases || {};
    $("cases-f").textContent = num(cases.F, 0);
    $("cases-l").textContent = num(cases.L, 0);
    $("cases-r").textContent = num(cases.R, 0);
    $("cases-cap").textContent = "/" + num(status.cases_capacity, 15);

    const evo = status.evolution || {};
    const gen = num(evo.generation, 0);
    const best = evo.best_fitness;
    let evoText = evo.running ? "running" : (gen > 0 ? "paused" : "waiting for cases");
    if (gen > 0) evoText += " · gen " + gen;
    if (typeof best === "number") evoText += " · best " + best.toFixed(3);
    $("evo").textContent = evoText;
    drawFitness(evo.history);

    const link = status.link || {};
    const linkEl = $("link");
    linkEl.dataset.ok = String(!!link.connected);
    linkEl.textContent = link.connected ? "link ok" : "link down";
    linkEl.title = link.detail || "motor link";
    const cam = status.camera || {};
    body.dataset.cameraStale = String(!!cam.stale);
    if (cam.stale) $("fps").textContent = "camera stale";

    const notes = [];
    if (status.faults && typeof status.faults === "object") {
      for (const [name, detail] of Object.entries(status.faults)) notes.push(name + ": " + detail);
    }
    if (status.notice) notes.push(String(status.notice));
    const notice = $("notice");
    notice.textContent = notes.join(" · ");
    notice.classList.toggle("hidden", notes.length === 0);

    const auto = mode === "autonomous";
    $("decision-row").classList.toggle("hidden", !auto);
    if (auto) {
      const d = status.decision;
      $("decision").textContent = typeof d === "number" ? (CMD_NAMES[d] || d) : (d || "—");
      const outs = Array.isArray(status.outputs) ? status.outputs : [];
      ["out-f", "out-l", "out-r"].forEach((id, i) => { $(id).value = num(outs[i], 0); });
    }
    const coach = status.coaching || {};
    $("coaching").classList.toggle("hidden", !(auto && coach.enabled));
    $("corrections").textContent = num(coach.corrections, 0);
    $("per-minute").textContent = num(coach.per_minute, 0).toFixed(1);
    updateRole();
    drawView();
  }

  function updateRole(reason) {
    const el = $("role");
    const open = body.dataset.conn === "open";
    const driving = open && role === "driver";
    el.dataset.role = driving ? "driver" : "watcher";
    el.textContent = driving ? "driving" : "watching";
    body.dataset.role = driving ? "driver" : "watcher";
    const t = $("takeover");
    t.classList.toggle("hidden", !open || driving);
    if (!driving && open) {
      $("takeover-text").textContent = hasDriver
        ? "Another phone is driving. You are watching."
        : "Nobody is driving.";
    }
    if (reason && !driving && open) $("takeover-text").textContent = reason + ". You are watching.";
    document.querySelectorAll("button.drive, button.mode, #btn-reset").forEach((b) => {
      b.disabled = !driving;
    });
  }

  function showBanner(text) { const b = $("banner"); b.textContent = text; b.classList.remove("hidden"); }
  function hideBanner() { $("banner").classList.add("hidden"); }

  // ------------------------------------------------------------------ hold to drive

  function startHold(cmd, by) {
    if (role !== "driver") return;
    if (held !== cmd || heldBy !== by) stopHold(false);
    held = cmd;
    heldBy = by;
    document.querySelectorAll("button.drive").forEach((b) => {
      b.dataset.held = String(b.dataset.cmd === cmd);
    });
    send({ type: "drive", command: cmd });
    clearInterval(repeatTimer);
    repeatTimer = setInterval(() => {
      if (!send({ type: "drive", command: cmd })) stopHold(false);
    }, REPEAT_MS);
  }

  function stopHold(tell) {
    clearInterval(repeatTimer);
    repeatTimer = null;
    const was = held;
    held = null;
    heldBy = null;
    document.querySelectorAll("button.drive").forEach((b) => { b.dataset.held = "false"; });
    if (was && tell !== false) send({ type: "release" });
  }

  document.querySelectorAll("button.drive").forEach((b) => {
    b.addEventListener("pointerdown", (ev) => {
      ev.preventDefault();
      try { b.setPointerCapture(ev.pointerId); } catch (err) { /* synthetic pointer */ }
      startHold(b.dataset.cmd, "p" + ev.pointerId);
    });
    const end = (ev) => { if (heldBy === "p" + ev.pointerId) stopHold(true); };
    b.addEventListener("pointerup", end);
    b.addEventListener("pointercancel", end);
    b.addEventListener("lostpointercapture", end);
    b.addEventListener("contextmenu", (ev) => ev.preventDefault());
  });

  const KEYS = { ArrowUp: "F", ArrowLeft: "L", ArrowRight: "R", KeyW: "F", KeyA: "L", KeyD: "R" };
  window.addEventListener("keydown", (ev) => {
    if (ev.code === "Space" || ev.code === "Escape") {
      ev.preventDefault();
      pressStop();
      return;
    }
    const cmd = KEYS[ev.code];
    if (!cmd) return;
    ev.preventDefault();
    if (ev.repeat && held === cmd) return; // our own timer repeats; the OS's autorepeat is ignored
    startHold(cmd, "key:" + ev.code);
  });
  window.addEventListener("keyup", (ev) => {
    if (heldBy === "key:" + ev.code) stopHold(true);
  });
  // Losing the page (app switch, screen off) must never leave a command held.
  window.addEventListener("blur", () => stopHold(true));
  document.addEventListener("visibilitychange", () => { if (document.hidden) stopHold(true); });

  // ------------------------------------------------------------------ buttons

  function pressStop() {
    stopHold(false);
    send({ type: "stop" });
  }
  $("btn-stop").addEventListener("pointerdown", (ev) => { ev.preventDefault(); pressStop(); });
  $("btn-stop").addEventListener("click", (ev) => { if (ev.detail === 0) pressStop(); });
  $("btn-reset").addEventListener("click", () => send({ type: "reset" }));
  $("btn-claim").addEventListener("click", () => send({ type: "claim" }));
  document.querySelectorAll("button.mode").forEach((b) => {
    b.addEventListener("click", () => { stopHold(true); send({ type: "mode", mode: b.dataset.mode }); });
  });
  window.addEventListener("resize", () => drawFitness((status.evolution || {}).history));

  drawView();
  connect();
})();
