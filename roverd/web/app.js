// roverd phone remote: websocket client, hold-to-drive, live view with regions, counters.
// Structure: everything the page shows lives in `state`; handlers (socket, pointer, keys,
// timers) change `state` through update(patch) or the hold functions, then call render(state),
// the only function that writes the DOM. The camera canvas is painted by draw(), from render
// and when a decoded frame arrives. `io` holds what no pixel depends on: the socket, the timers,
// the decoded frame, the backoff, the frame counters and the case thumbnails received. What the
// page knows of its link (pings, pongs, the pending STOP) is link.js's RoverLink; the notices
// a person is shown, each for at least NOTICE_MIN_MS, are notices.js's NoticeBoard.
"use strict";

(function () {
  const VERSION = 1;
  const REPEAT_MS = 100; // the server's hold timeout is ~300 ms: three repeats may be lost
  const PING_MS = 250; // while shown: the server stops Autonomous when no page has been heard for ~1 s
  const LOST_MS = 1000; // a ping unanswered this long: the link is lost (three more went since)
  const REOPEN_MS = 3000; // lost this long more: the socket is given up for a fresh one
  const FRAME_W = 640;
  const FRAME_H = 480;
  const MODE_LABELS = {
    idle: "Idle", train_vision: "Train Vision", training: "Training",
    autonomous: "Autonomous", estop: "E-STOP",
  };
  const CMD_NAMES = ["F", "L", "R"];
  const EDIT_MODES = ["idle", "train_vision", "training"]; // the server refuses edits in the others
  const CONFIRM_MS = 4000; // a second tap within this long confirms Clear cases / Clear road / Fresh lineage
  const CASES_RETRY_MS = 3000; // a case list asked for and not answered is asked for again after this
  const CASES_EVERY_MS = 1000; // at most one case list a second while cases change (the server allows 2)
  const CONFIRM_TEXT = {
    clear_cases: "Tap again: delete every case", clear_road: "Tap again: delete the road",
    fresh_lineage: "Tap again: start over",
  };
  const KEYS = { ArrowUp: "F", ArrowLeft: "L", ArrowRight: "R", KeyW: "F", KeyA: "L", KeyD: "R" };
  const NOTICE_MIN_MS = 5000; // a notice stays at least this long, whatever comes after it
  const NOTICES_KEPT = 4; // the newest and those younger than NOTICE_MIN_MS, at most this many

  const $ = (id) => document.getElementById(id);
  const body = document.body;
  const el = {
    conn: $("conn"), role: $("role"), link: $("link"), banner: $("banner"),
    view: $("view"), modeTag: $("mode-tag"), fps: $("fps"), estop: $("estop"), notice: $("notice"),
    untaught: $("untaught"), routine: $("routine"), dock: $("dock"),
    road: $("road"), roadMeter: $("road-meter"), fitness: $("fitness"), evo: $("evo"),
    casesF: $("cases-f"), casesL: $("cases-l"), casesR: $("cases-r"), casesCap: $("cases-cap"),
    decisionRow: $("decision-row"), decision: $("decision"),
    outs: [$("out-f"), $("out-l"), $("out-r")],
    coaching: $("coaching"), presses: $("presses"), kept: $("kept"), corrections: $("corrections"),
    approvals: $("approvals"), perMinute: $("per-minute"), rateNote: $("rate-note"),
    trend: $("press-trend"), trendNote: $("trend-note"), fitnessNote: $("fitness-note"),
    guide: $("guide"),
    takeover: $("takeover"), takeoverText: $("takeover-text"),
    boxes: $("boxes"), boxesList: $("boxes-list"),
    stop: $("btn-stop"), reset: $("btn-reset"), claim: $("btn-claim"),
    undo: $("btn-undo"), review: $("btn-review"), reviewCount: $("review-count"),
    reviewPanel: $("review"), caseGrid: $("case-grid"), reviewNote: $("review-note"),
    confirms: Array.from(document.querySelectorAll(".review-actions button")),
    buttons: Array.from(document.querySelectorAll("button")),
    modes: Array.from(document.querySelectorAll("button.mode")),
    drives: Array.from(document.querySelectorAll("button.drive")),
  };
  const ctx = el.view.getContext("2d");

  // The token travels in the query once; the server sets a cookie, so drop it from the address bar.
  const token = new URLSearchParams(location.search).get("token");
  if (token && history.replaceState) history.replaceState(null, "", location.pathname);

  const state = {
    conn: "connecting",     // "connecting" | "open" | "closed"
    connText: "connecting…",
    role: "watcher",        // what the server last said this phone is: "driver" | "watcher"
    hasDriver: false,
    roleReason: null,       // why the server took the wheel away; shown until the next status
    clients: null,          // how many phones are connected (null until the first status)
    status: null,           // the server's status dict (null until the first status)
    held: null,             // the command being held: "F" | "L" | "R" | null
    heldBy: null,           // the pointer id ("p<id>") or "key:<code>" holding it
    autoClaimed: false,     // this connection already took the wheel once because nobody drove
    stopPending: false,     // a STOP no pong has confirmed yet; shown as not sent while the link is down
    fpsText: "— fps",
    review: false,          // the stored cases are shown
    cases: null,            // the server's last case list: {version, list: [{serial, command, ...}]}
    confirm: null,          // the action whose first tap waits for a second: "clear_cases" | ...
    untaughtSeen: 0,        // the presses that taught nothing when the person last tapped their note
  };

  const link = new window.RoverLink(LOST_MS, REOPEN_MS); // pings, pongs and the pending STOP (link.js)
  const notices = new window.NoticeBoard(NOTICE_MIN_MS, NOTICES_KEPT); // what a person is told (notices.js)

  const io = {
    ws: null,
    retryMs: 500,
    reconnectTimer: null,
    pingTimer: null,
    repeatTimer: null,
    expectFrame: false,     // a "frame" notice came: the next binary message is its JPEG
    bitmap: null,           // the last decoded frame
    frames: 0,
    fpsSince: performance.now(),
    thumbs: new Map(),      // case serial -> its thumbnail as a data: URL (a serial's never changes)
    casesAsked: null,       // {version, at}: the case list asked for last
    seen: null,             // the newest status seq shown: the pings say it (watching means seeing)
    confirmTimer: null,
    noticeTimer: null,      // renders when an older notice has stayed its NOTICE_MIN_MS
  };

  function update(patch) {
    Object.assign(state, patch);
    render(state);
  }

  function num(v, d) { return typeof v === "number" && isFinite(v) ? v : d; }
  function cameraStale(s) { return !!((s.status || {}).camera || {}).stale; }

  // ------------------------------------------------------------------ connection

  function wsUrl() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const query = token ? "?token=" + encodeURIComponent(token) : "";
    return scheme + "://" + location.host + "/ws" + query;
  }

  function setConn(conn, connText) {
    update({ conn, connText, roleReason: null });
  }

  function connect() {
    clearTimeout(io.reconnectTimer);
    setConn("connecting", "connecting…");
    let socket;
    try {
      socket = new WebSocket(wsUrl());
    } catch (err) {
      scheduleReconnect();
      return;
    }
    socket.binaryType = "blob";
    io.ws = socket;
    socket.onopen = () => {
      io.retryMs = 500;
      link.opened();
      if (link.stopPending) sendStop(); // the pending STOP goes first, before anything else
      state.autoClaimed = false;
      io.thumbs.clear(); // another daemon run may number its cases afresh
      io.casesAsked = null;
      io.seen = null; // another daemon run numbers its statuses afresh
      notices.reconnected(); // and its notices
      state.cases = null;
      setConn("open", "connected");
      clearInterval(io.pingTimer);
      io.pingTimer = setInterval(watchLink, PING_MS);
    };
    // a socket given up (no answer) may still deliver what it held: only the current one counts
    socket.onmessage = (ev) => { if (io.ws === socket) onMessage(ev.data); };
    socket.onclose = (ev) => {
      if (io.ws !== socket) return;
      dropSocket();
      // 4401: the pairing token was replaced (roverd token --rotate); the reason says what to do
      scheduleReconnect(ev.code === 4401 ? ev.reason + " · " : "");
    };
    socket.onerror = () => { /* onclose follows */ };
  }

  function dropSocket() {
    io.ws = null;
    clearInterval(io.pingTimer);
    link.opened(); // nothing is outstanding on the next socket; a pending STOP goes again
    stopHold(false);
  }

  // Every PING_MS while a socket is open: is the link answering? A hidden page (screen off, app
  // switched) sends no pings: nobody is watching it, and the server stops Autonomous.
  function watchLink() {
    const now = performance.now();
    if (link.check(now)) {
      const silent = "no answer for " + Math.floor(link.silentFor(now) / 1000) + " s";
      if (link.shouldReopen(now)) {
        const socket = io.ws;
        dropSocket();
        try { socket.close(4000, "no answer to pings"); } catch (err) { /* closing already */ }
        scheduleReconnect(silent + " · ");
        return;
      }
      stopHold(false); // nothing but STOP goes out while lost (send)
      setConn("lost", silent);
      return;
    }
    if (!document.hidden && link.shouldPing()) ping(now);
  }

  function ping(now) {
    const message = { type: "ping", id: link.ping(now) };
    if (io.seen !== null) message.seen = io.seen;
    send(message);
  }

  function scheduleReconnect(why) {
    const secs = Math.round(io.retryMs / 100) / 10;
    setConn("closed", why + "reconnecting in " + secs + " s");
    io.reconnectTimer = setTimeout(connect, io.retryMs);
    io.retryMs = Math.min(io.retryMs * 2, 5000);
  }

  // Only STOP and its ping go into a socket whose link is lost: when the link returns, they
  // are the first to arrive.
  function send(message) {
    if (!io.ws || io.ws.readyState !== WebSocket.OPEN) return false;
    if (link.lost && message.type !== "stop" && message.type !== "ping") return false;
    message.v = VERSION;
    io.ws.send(JSON.stringify(message));
    return true;
  }

  // ask.js: the rover's questions ("Not sure here: show me", "Go on") and the sure mark
  const ask = window.RoverAsk ? window.RoverAsk(send) : null;

  function onMessage(data) {
    if (typeof data !== "string") {
      if (io.expectFrame) {
        io.expectFrame = false;
        onFrame(data);
      }
      return;
    }
    let msg;
    try { msg = JSON.parse(data); } catch (err) { return; }
    switch (msg.type) {
      case "status": {
        const status = msg.status || {};
        Object.assign(state, {
          status, role: msg.role, hasDriver: msg.has_driver, clients: msg.clients, roleReason: null,
        });
        if ((status.camera || {}).stale) state.fpsText = "camera stale";
        noteNotice(status, performance.now());
        if (!state.autoClaimed) {
          // Only the first status after connecting: nobody drives, so take the wheel once. Later,
          // nobody driving may be a box's radio dropout; its wheel waits for it (or a Take over).
          state.autoClaimed = true;
          if (state.role === "watcher" && !state.hasDriver) send({ type: "claim" });
        }
        if (state.review) askCases(false);
        render(state);
        if (Number.isInteger(status.seq) && status.seq >= 0) io.seen = status.seq;
        break;
      }
      case "cases": {
        for (const c of Array.isArray(msg.cases) ? msg.cases : []) {
          if (c.thumb) io.thumbs.set(c.serial, "data:image/jpeg;base64," + c.thumb);
        }
        state.cases = { version: msg.version, list: Array.isArray(msg.cases) ? msg.cases : [] };
        render(state);
        break;
      }
      case "role":
        state.role = msg.role;
        state.roleReason = msg.reason || null;
        if (state.role !== "driver") stopHold(false); // renders
        else render(state);
        break;
      case "frame":
        io.expectFrame = true;
        if (ask) ask.frame(msg.camera);  // the camera frame the JPEG shows
        break;
      case "pong": {
        const answer = link.pong(msg.id, performance.now());
        if (answer.recovered) setConn("open", "connected");
        if (answer.confirmed) update({ stopPending: link.stopPending });
        break;
      }
      case "error":
        if (msg.field !== "(rate)") console.warn("roverd refused a message:", msg.field, msg.message);
        break;
      default:
        break;
    }
  }

  // A notice the status brings, and a render when an older one's time is up.
  function noteNotice(status, now) {
    if (notices.note(status.notice_seq, String(status.notice || ""), now)) armNoticeTimer(now);
  }

  function armNoticeTimer(now) {
    clearTimeout(io.noticeTimer);
    const due = notices.nextChange(now);
    if (due === null) return;
    io.noticeTimer = setTimeout(() => {
      render(state);
      armNoticeTimer(performance.now());
    }, due + 20);
  }

  // The stored cases, while the review is open: asked for when the status says they changed
  // (once per version, again if unanswered), with the thumbnails of the serials not seen yet.
  function askCases(force) {
    const version = (state.status || {}).cases_version;
    const have = state.cases ? state.cases.version : null;
    const asked = io.casesAsked;
    const now = performance.now();
    if (!force && version === have) return;
    if (!force && asked && asked.version === version && now - asked.at < CASES_RETRY_MS) return;
    if (!force && asked && now - asked.at < CASES_EVERY_MS) return; // the next status asks again
    let after = 0;
    for (const serial of io.thumbs.keys()) after = Math.max(after, serial);
    if (send({ type: "cases", after })) io.casesAsked = { version, at: now };
  }

  // ------------------------------------------------------------------ live view

  function onFrame(blob) {
    io.frames += 1;
    const now = performance.now();
    if (now - io.fpsSince > 1000) {
      const fps = io.frames * 1000 / (now - io.fpsSince);
      io.frames = 0;
      io.fpsSince = now;
      if (!cameraStale(state)) update({ fpsText: "view " + fps.toFixed(0) + " fps" });
    }
    if (!window.createImageBitmap) return;
    createImageBitmap(blob).then((bmp) => {
      if (io.bitmap && io.bitmap.close) io.bitmap.close();
      io.bitmap = bmp;
      if (ask) ask.shown();
      draw();
    }).catch(() => {});
  }

  // The camera canvas: the last frame (or a placeholder), the regions and the sample box.
  function draw() {
    const status = state.status || {};
    const w = el.view.width, h = el.view.height;
    if (io.bitmap) ctx.drawImage(io.bitmap, 0, 0, w, h);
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
      // white dashes on a dark line: seen on blue felt, grey floor or a bright frame alike
      const rect = [x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy];
      ctx.lineWidth = 5;
      ctx.strokeStyle = "rgba(0, 0, 0, 0.75)";
      ctx.strokeRect(...rect);
      ctx.lineWidth = 3;
      ctx.setLineDash([8, 5]);
      ctx.strokeStyle = "rgba(255, 255, 255, 1)";
      ctx.strokeRect(...rect);
      ctx.setLineDash([]);
    }
  }

  // ------------------------------------------------------------------ render

  function setText(node, text) {
    text = String(text);
    if (node.textContent !== text) node.textContent = text;
  }
  function setData(node, key, value) {
    value = String(value);
    if (node.dataset[key] !== value) node.dataset[key] = value;
  }
  function show(node, visible) { node.classList.toggle("hidden", !visible); }

  function render(s) {
    const open = s.conn === "open";
    const driving = open && s.role === "driver";

    // connection: the bar, the dot (body[data-conn]) and the banner
    setData(body, "conn", s.conn);
    setData(el.conn, "state", s.conn);
    setText(el.conn, s.connText);
    if (!open) {
      setText(el.banner, s.conn === "lost" ? "The rover does not answer (" + s.connText + "): the link is lost"
        : "Disconnected from the rover — " + s.connText);
    }
    show(el.banner, !open);

    // role: the pill and the take-over strip
    setData(el.role, "role", driving ? "driver" : "watcher");
    setText(el.role, driving ? "driving" : "watching");
    setData(body, "role", driving ? "driver" : "watcher");
    show(el.takeover, open && !driving);
    if (open && !driving) {
      setText(el.takeoverText, s.roleReason ? s.roleReason + ". You are watching."
        : s.hasDriver ? "Another phone is driving. You are watching." : "Nobody is driving.");
    }
    if (s.clients !== null) setData(body, "clients", s.clients);

    // The one rule for controls: STOP always works, "Take over" and "Review cases" need a
    // connection, everything else (drive, modes, reset, the teaching data) needs the wheel;
    // the teaching data also a mode in which a person drives by hand (the server's rule too).
    const mode = (s.status || {}).mode || "idle";
    const editable = driving && EDIT_MODES.includes(mode);
    for (const b of el.buttons) {
      b.disabled = b === el.stop ? false : b === el.claim || b === el.review ? !open
        : b.classList.contains("edit") ? !editable : !driving;
    }

    // STOP's face: not sent (pressed while the link is down; it goes out when the link
    // returns), latched, or ready
    const unsent = s.stopPending && !open;
    setData(el.stop, "unsent", unsent);
    setText(el.stop, unsent ? "STOP NOT SENT" : s.status && s.status.estop ? "STOPPED" : "STOP");
    el.stop.title = unsent ? "no link: the STOP goes out the moment the link returns" : "emergency stop";
    for (const b of el.drives) setData(b, "held", b.dataset.cmd === s.held);
    setText(el.fps, s.fpsText);

    const [guide, tone] = nextStep(s);
    setText(el.guide, guide);
    setData(el.guide, "tone", tone);
    if (s.status) renderStatus(s.status);
    renderBoxes(s.status && s.status.ble, driving);
    renderReview(s, editable);
    renderNotices(s.status || {});
    // what scrolls ends above the dock, however tall STOP's words make it
    const dockH = el.dock.offsetHeight + "px";
    if (body.style.getPropertyValue("--dock-h") !== dockH) body.style.setProperty("--dock-h", dockH);
    draw();
  }

  // The notices: the conditions that hold now (faults, a failed evolution, the colours, what
  // the restore lost), then the server's notices newest first, each shown at least
  // NOTICE_MIN_MS (an Undo's result is not replaced within a second). Routine lines (a
  // controller swapped in) are not notices: they have their own line (#routine).
  function renderNotices(status) {
    const lines = [];
    if (status.faults && typeof status.faults === "object") {
      for (const [name, detail] of Object.entries(status.faults)) lines.push(["fault", name + ": " + detail]);
    }
    const evo = status.evolution || {};
    if (evo.error) lines.push(["fault", "evolution failed: " + String(evo.error)]);
    if (status.colour_warning) lines.push(["warn", String(status.colour_warning)]);  // the road's colours may no longer match
    if (status.restore_warning) lines.push(["warn", String(status.restore_warning)]);  // teaching the restore lost
    notices.shown(performance.now()).forEach((text, i) => lines.push([i === 0 ? "notice" : "old", text]));
    const key = JSON.stringify(lines);
    if (el.notice.dataset.key !== key) {
      el.notice.dataset.key = key;
      el.notice.replaceChildren(...lines.map(([kind, text]) => {
        const p = document.createElement("p");
        p.className = "notice";
        p.dataset.kind = kind === "old" ? "notice" : kind;
        p.dataset.age = kind === "old" ? "old" : "new";
        p.textContent = text;
        return p;
      }));
    }
    show(el.notice, lines.length > 0);
    const routine = String(status.routine || "");
    setText(el.routine, routine);
    show(el.routine, routine !== "");
  }

  // The stored cases (newest first), each its thumbnail, command and source; a tap excludes it
  // from learning or gives it back. The grid is rebuilt only when the list changed.
  function renderReview(s, editable) {
    const st = s.status || {};
    const stored = num(st.cases_stored, 0), excluded = num(st.cases_excluded, 0);
    setText(el.reviewCount, "(" + stored + (excluded ? ", " + excluded + " excluded" : "") + ")");
    el.review.setAttribute("aria-expanded", String(s.review));
    const mode = st.mode || "idle";
    setText(el.reviewNote, s.role !== "driver" ? "You are watching: the driver changes the cases."
      : EDIT_MODES.includes(mode) ? "Newest first. Tap a case to keep it from learning (it stays stored); tap it again to use it."
        : "Cases change only in Idle, Train Vision or Training: switch mode (or reset the e-stop) first.");
    show(el.reviewPanel, s.review);
    for (const b of el.confirms) {
      const asking = s.confirm === b.dataset.action;
      setData(b, "confirm", asking);
      if (!b.dataset.label) b.dataset.label = b.textContent;
      setText(b, asking ? CONFIRM_TEXT[b.dataset.action] : b.dataset.label);
    }
    if (!s.review) return;
    const list = s.cases ? s.cases.list : null;
    const key = JSON.stringify([s.cases ? s.cases.version : null, list ? list.length : -1, io.thumbs.size]);
    if (el.caseGrid.dataset.key !== key) {
      el.caseGrid.dataset.key = key;
      el.caseGrid.replaceChildren();
      if (!list || list.length === 0) {
        const li = document.createElement("li");
        li.className = "empty";
        li.textContent = list ? "No cases stored yet: drive in Training to teach." : "Loading the cases…";
        el.caseGrid.appendChild(li);
      }
      for (const c of (list || []).slice().reverse()) {
        const li = document.createElement("li");
        const b = document.createElement("button");
        b.type = "button";
        b.dataset.serial = String(c.serial);
        b.dataset.excluded = String(!!c.excluded);
        b.dataset.command = String(c.command);
        b.title = "case " + c.serial + ": " + (c.excluded ? "tap to use it again" : "tap to keep it from learning");
        const img = document.createElement("img");
        img.alt = "case " + c.serial + " (" + c.command + ")";
        img.width = 80;
        img.height = 60;
        const src = io.thumbs.get(c.serial);
        if (src) img.src = src;
        const label = document.createElement("span");
        const cmd = document.createElement("b");
        cmd.textContent = String(c.command);
        label.append(cmd, " · " + String(c.source));
        b.append(img, label);
        li.appendChild(b);
        el.caseGrid.appendChild(li);
      }
    }
    for (const b of el.caseGrid.querySelectorAll("button")) b.disabled = !editable;
  }

  // The BLE button boxes (status.ble, only with the BLE remote on): the paired ones, and the ones
  // seen but not paired, which the driver can pair. The list is rebuilt only when it changed.
  function renderBoxes(ble, driving) {
    show(el.boxes, !!ble);
    if (!ble) return;
    const rows = [];
    for (const b of Array.isArray(ble.paired) ? ble.paired : []) {
      rows.push({ address: String(b.address), name: String(b.name || ""), paired: true, fixed: !!b.configured });
    }
    for (const b of Array.isArray(ble.unpaired) ? ble.unpaired : []) {
      rows.push({ address: String(b.address), name: String(b.name || ""), paired: false, fixed: false });
    }
    const key = JSON.stringify([rows, ble.error || ""]);
    if (el.boxesList.dataset.key !== key) {
      el.boxesList.dataset.key = key;
      el.boxesList.replaceChildren();
      if (ble.error) rows.unshift({ address: String(ble.error), name: "", paired: false, fixed: true });
      if (rows.length === 0) rows.push({ address: "no box seen yet", name: "", paired: false, fixed: true });
      for (const row of rows) {
        const li = document.createElement("li");
        li.dataset.paired = String(row.paired);
        const label = document.createElement("span");
        label.textContent = row.address + (row.name ? " · " + row.name : "") + (row.paired ? " (paired)" : "");
        li.appendChild(label);
        if (!row.fixed) {
          const button = document.createElement("button");
          button.type = "button";
          button.dataset.address = row.address;
          button.dataset.action = row.paired ? "unpair" : "pair";
          button.textContent = row.paired ? "Forget" : "Pair";
          li.appendChild(button);
        }
        el.boxesList.appendChild(li);
      }
    }
    // pairing is the driver's, like the modes
    for (const b of el.boxesList.querySelectorAll("button")) b.disabled = !driving;
  }

  // The directions with fewer than cases_min cases: the guide's rule, marked on the counters.
  function shortOf(st) {
    const cases = st.cases || {}, need = num(st.cases_min, 10);
    return CMD_NAMES.filter((c) => num(cases[c], 0) < need);
  }

  // The one line that says what to do next, from the connection and the rover's status.
  // Returns [text, tone]: tone "" (a step of the way), "warn" or "stop".
  function nextStep(s) {
    const st = s.status;
    if (s.conn === "lost") return ["The rover does not answer: nothing you press reaches it, and it stops by itself. STOP goes out when the link returns.", "stop"];
    if (s.conn !== "open") return ["Not connected: reconnecting to the rover. Nothing you press reaches it.", "stop"];
    if (!st) return ["Connected; waiting for the rover's status…", ""];
    if (st.estop) return ["Stopped. When it is safe, press Reset, then choose a mode.", "stop"];
    const faults = Object.keys(st.faults || {});
    if (faults.length) return ["Driving is blocked (" + faults.join(", ") + "): see the notice; it clears by itself once fixed.", "warn"];
    const evo = st.evolution || {};
    if (evo.error) return ["Evolution failed: " + evo.error, "warn"];
    const mode = st.mode || "idle";
    const road = num(st.road, 0), roadCap = num(st.road_capacity, 30);
    const cases = st.cases || {}, need = num(st.cases_min, 10);
    const short = shortOf(st);
    if (mode === "autonomous") return ["The rover drives itself. Hold a direction to correct it; STOP at any time.", ""];
    if (s.role !== "driver") return ["You are watching. Press Take over to drive.", ""];
    if (road < roadCap) {
      return mode === "train_vision"
        ? ["Drive along the road: every press learns its colour (" + road + "/" + roadCap + ").", ""]
        : ["Step 1 of 3: choose Train Vision and drive along the road (" + road + "/" + roadCap + ").", ""];
    }
    if (short.length) {
      const left = short.map((c) => c + " " + (need - num(cases[c], 0))).join(", ");
      return mode === "training"
        ? ["Drive as the road asks: each press is a lesson. Still needed: " + left + ".", ""]
        : ["Step 2 of 3: choose Training and drive each way (still needed: " + left + ").", ""];
    }
    if (!st.controller) return ["Step 3 of 3: the rover is learning; keep driving in Training while the first controller evolves.", ""];
    return ["Ready: choose Auto to let the rover drive itself, and hold a direction to correct it.", ""];
  }

  // The parts of the page that show the server's status dict; called by render only.
  function renderStatus(status) {
    const mode = status.mode || "idle";
    const estop = !!status.estop;
    setData(body, "mode", mode);
    setData(body, "estop", estop);
    setText(el.modeTag, MODE_LABELS[mode] || mode);
    for (const b of el.modes) b.setAttribute("aria-pressed", String(b.dataset.mode === mode));
    show(el.estop, estop);
    setData(el.estop, "estop", estop);

    const road = num(status.road, 0), roadCap = num(status.road_capacity, 30);
    setText(el.road, road + "/" + roadCap);
    el.roadMeter.max = roadCap;
    el.roadMeter.value = road;

    // the counters mark what the guide's rule counts: a direction short of cases_min
    const cases = status.cases || {};
    const short = shortOf(status);
    for (const [node, c] of [[el.casesF, "F"], [el.casesL, "L"], [el.casesR, "R"]]) {
      setText(node, num(cases[c], 0));
      setData(node, "short", short.includes(c));
    }
    setText(el.casesCap, num(status.cases_min, 10) + " each to start · keeps " + num(status.cases_capacity, 15));

    // The fitness is an error (0 is perfect), on the cases evolution has now: it rises when
    // harder cases arrive, which is no step back, so it is named with its cases.
    const evo = status.evolution || {};
    const gen = num(evo.generation, 0);
    const best = evo.best_fitness;
    const coached = (status.coaching || {}).coached || {};
    const used = CMD_NAMES.reduce((n, c) => n + num(cases[c], 0) + num(coached[c], 0), 0);
    let evoText;
    if (evo.error) evoText = "failed";
    else if (mode === "autonomous") evoText = evo.running ? "learning from your corrections" : "paused while the rover drives";
    else if (evo.running) evoText = "running";
    else if (gen > 0 && status.controller) evoText = "done: try Auto";
    else evoText = gen > 0 ? "paused" : "waiting for cases";
    if (gen > 0) evoText += " · gen " + gen;
    if (typeof best === "number") evoText += " · error " + best.toFixed(3) + " on " + used + " cases (lower is better)";
    setText(el.evo, evoText);
    const breaks = drawFitness(evo.history, evo.breaks);
    show(el.fitnessNote, breaks > 0);

    // what the status said of the link is old news once the page is cut off from the rover
    const motors = state.conn === "open" ? status.link || {} : null;
    setData(el.link, "ok", motors ? !!motors.connected : "unknown");
    setText(el.link, !motors ? "link ?" : motors.connected ? "link ok" : "link down");
    el.link.title = motors ? motors.detail || "motor link" : "no connection to the rover";
    setData(body, "cameraStale", !!(status.camera || {}).stale);

    renderUntaught(status.labels || {});

    const auto = mode === "autonomous";
    show(el.decisionRow, auto);
    if (auto) {
      const d = status.decision;
      setText(el.decision, typeof d === "number" ? (CMD_NAMES[d] || d) : (d || "—"));
      const outs = Array.isArray(status.outputs) ? status.outputs : [];
      el.outs.forEach((meter, i) => { meter.value = num(outs[i], 0); });
    }
    renderCoaching(status.coaching || {}, auto);
    if (ask) ask.render(status, state.role === "driver");  // the question and the sure mark
  }

  // Presses that stored no case: shown, with the latest reason, until the person taps the note.
  function renderUntaught(labels) {
    const total = num(labels.presses_untaught_total, 0);
    const unseen = total - Math.min(state.untaughtSeen, total);
    if (unseen > 0) {
      const what = unseen === 1 ? "1 press taught nothing" : unseen + " presses taught nothing";
      setText(el.untaught, what + ": " + String(labels.latest_untaught || "") + " (tap to hide)");
    }
    el.untaught.dataset.total = String(total);
    show(el.untaught, unseen > 0);
  }

  // Coaching: presses and the cases kept apart (a held press stores a case per step), the
  // press rate (blank until the server says it means something) and presses by minute.
  // Shown in Autonomous, and after it while there is something to read.
  function renderCoaching(coach, auto) {
    const coached = num(coach.coached_s, 0);
    show(el.coaching, !!coach.enabled && (auto || coached > 0));
    if (!coach.enabled) return;
    setText(el.presses, num(coach.interventions, 0));
    setText(el.kept, num(coach.kept, 0));
    setText(el.corrections, num(coach.corrections, 0));
    setText(el.approvals, num(coach.approvals, 0));
    const rate = typeof coach.per_minute === "number" && isFinite(coach.per_minute) ? coach.per_minute : null;
    const span = num(coach.rate_span_s, num(coach.window_s, 120)); // the coached time it is over
    setText(el.perMinute, rate !== null ? rate.toFixed(1) : "–");
    setText(el.rateNote, rate !== null ? "over the last " + spanText(span) + " of coaching"
      : "after 30 s of coaching and 3 presses");
    const trend = Array.isArray(coach.trend) ? coach.trend.map((v) => num(v, 0)) : [];
    const from = num(coach.trend_from, 0);
    setText(el.trendNote, trend.length ? "presses per minute of coaching, minutes " + (from + 1) + "–" + (from + trend.length)
      + (rate !== null ? "; dashed: the rate" : "")
      : "presses per minute of coaching: the chart starts after the first minute");
    if (!el.coaching.classList.contains("hidden")) drawTrend(trend, rate);
  }

  // "45 s", "1.5 min", "2 min"
  function spanText(seconds) {
    return seconds < 60 ? Math.round(seconds) + " s" : Math.round(seconds / 6) / 10 + " min";
  }

  function sizedCanvas(c) {
    const dpr = window.devicePixelRatio || 1;
    const cw = Math.max(1, Math.round(c.clientWidth * dpr));
    const ch = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== cw || c.height !== ch) { c.width = cw; c.height = ch; }
    const g = c.getContext("2d");
    g.clearRect(0, 0, cw, ch);
    return [g, cw, ch, dpr];
  }

  // Presses in each whole minute of coaching as bars, the newest at the right: falling bars
  // are the rover needing fewer corrections. At least 10 slots, so two minutes are not two slabs.
  // The rate (`rate`, over the newest coached time, the minute under way too) is a dashed line
  // on the same scale, whose top is the larger of the bars and the rate: the figure beside the
  // chart is never above the chart's own top.
  function drawTrend(trend, rate) {
    const c = el.trend;
    const [g, cw, ch, dpr] = sizedCanvas(c);
    setData(c, "minutes", trend.length);
    g.strokeStyle = "#2c333d";
    g.lineWidth = 1;
    g.beginPath(); g.moveTo(0, ch - 0.5); g.lineTo(cw, ch - 0.5); g.stroke();
    const top = Math.max(1, ...trend, rate === null ? 0 : rate);
    setData(c, "top", trend.length || rate !== null ? top : "");
    setData(c, "rate", rate === null ? "" : rate);
    if (!trend.length && rate === null) return;
    const slots = Math.max(10, trend.length);
    const w = cw / slots;
    const pad = 12 * dpr; // room for the scale's label
    const yOf = (v) => ch - 1 - (ch - pad) * v / top;
    g.fillStyle = "#f0b429";
    trend.forEach((v, i) => {
      const x = cw - (trend.length - i) * w;
      g.fillRect(x + w * 0.15, yOf(v), Math.max(1, w * 0.7), ch - 1 - yOf(v));
    });
    if (rate !== null) {
      g.strokeStyle = "#3fa7ff";
      g.lineWidth = 1.5 * dpr;
      g.setLineDash([4 * dpr, 3 * dpr]);
      const y = Math.round(yOf(rate)) + 0.5;
      g.beginPath(); g.moveTo(0, y); g.lineTo(cw, y); g.stroke();
      g.setLineDash([]);
    }
    g.fillStyle = "#8a96a3";
    g.font = Math.round(10 * dpr) + "px system-ui, sans-serif";
    g.fillText("top " + (Math.round(top * 10) / 10) + "/min", 2 * dpr, 10 * dpr);
  }

  // The best-fitness curve on one scale (minimised: it falls as it improves), cut where the
  // case set changed (`breaks`: the first point on other cases), a dashed line at each cut:
  // fitness on other cases is not comparable, so the pieces are not joined and only the
  // newest, on the cases evolution uses now, is drawn bright. Returns the cuts drawn.
  function drawFitness(history, breaks) {
    const c = el.fitness;
    const [g, cw, ch, dpr] = sizedCanvas(c);
    const points = (history || []).map((v) => (typeof v === "number" && isFinite(v) ? v : null));
    const values = points.filter((v) => v !== null);
    const n = points.length;
    const cuts = (Array.isArray(breaks) ? breaks : []).filter((i) => Number.isInteger(i) && i > 0 && i < n);
    setData(c, "breaks", cuts.length);
    if (values.length < 2) {
      setData(c, "segments", 0);
      g.fillStyle = "#5b6672";
      g.font = Math.round(12 * dpr) + "px system-ui, sans-serif";
      g.fillText("error by generation: lower is better", 4 * dpr, ch / 2 + 4 * dpr);
      return 0;
    }
    let lo = Math.min(...values), hi = Math.max(...values);
    if (hi - lo < 1e-6) { lo -= 0.05; hi += 0.05; }
    const pad = 4 * dpr;
    const xOf = (i) => pad + (cw - 2 * pad) * i / Math.max(1, n - 1);
    const yOf = (v) => ch - pad - (ch - 2 * pad) * (v - lo) / (hi - lo);
    g.strokeStyle = "#2c333d";
    g.lineWidth = 1;
    g.beginPath(); g.moveTo(0, ch - 0.5); g.lineTo(cw, ch - 0.5); g.stroke();
    g.strokeStyle = "rgba(240, 180, 41, 0.7)";
    g.setLineDash([3 * dpr, 3 * dpr]);
    for (const i of cuts) {
      const x = Math.round((xOf(i - 1) + xOf(i)) / 2) + 0.5;
      g.beginPath(); g.moveTo(x, 0); g.lineTo(x, ch); g.stroke();
    }
    g.setLineDash([]);
    const starts = [0, ...cuts.slice().sort((a, b) => a - b)];
    starts.forEach((start, k) => {
      const end = k + 1 < starts.length ? starts[k + 1] : n;
      const newest = k === starts.length - 1;
      g.strokeStyle = g.fillStyle = newest ? "#2fbf71" : "#4d6b5a";
      g.lineWidth = (newest ? 2 : 1.5) * dpr;
      g.beginPath();
      let drawn = 0, last = start;
      for (let i = start; i < end; i++) {
        if (points[i] === null) continue;
        if (drawn++ === 0) g.moveTo(xOf(i), yOf(points[i])); else g.lineTo(xOf(i), yOf(points[i]));
        last = i;
      }
      if (drawn === 1) g.fillRect(xOf(last) - 1.5 * dpr, yOf(points[last]) - 1.5 * dpr, 3 * dpr, 3 * dpr);
      else if (drawn > 1) g.stroke();
    });
    setData(c, "segments", starts.length);
    return cuts.length;
  }

  // ------------------------------------------------------------------ hold to drive

  function startHold(cmd, by) {
    if (state.role !== "driver" || state.conn !== "open") return;
    if (state.held !== cmd || state.heldBy !== by) stopHold(false);
    update({ held: cmd, heldBy: by });
    send({ type: "drive", command: cmd });
    clearInterval(io.repeatTimer);
    io.repeatTimer = setInterval(() => {
      if (!send({ type: "drive", command: cmd })) stopHold(false);
    }, REPEAT_MS);
  }

  // `up`: the finger or key was lifted (with whole steps the press's first step then runs to
  // its end); any other release (a lost touch, window or page) stops the rover at once.
  function stopHold(tell, up) {
    clearInterval(io.repeatTimer);
    io.repeatTimer = null;
    const was = state.held;
    update({ held: null, heldBy: null });
    if (was && tell !== false) send(up === true ? { type: "release", up: true } : { type: "release" });
  }

  for (const b of el.drives) {
    b.addEventListener("pointerdown", (ev) => {
      ev.preventDefault();
      try { b.setPointerCapture(ev.pointerId); } catch (err) { /* synthetic pointer */ }
      startHold(b.dataset.cmd, "p" + ev.pointerId);
    });
    const end = (ev) => { if (state.heldBy === "p" + ev.pointerId) stopHold(true, ev.type === "pointerup"); };
    b.addEventListener("pointerup", end);
    b.addEventListener("pointercancel", end);
    b.addEventListener("lostpointercapture", end);
    b.addEventListener("contextmenu", (ev) => ev.preventDefault());
  }

  window.addEventListener("keydown", (ev) => {
    if (ev.code === "Space" || ev.code === "Escape") {
      ev.preventDefault();
      pressStop();
      return;
    }
    const cmd = KEYS[ev.code];
    if (!cmd) return;
    ev.preventDefault();
    if (ev.repeat && state.held === cmd) return; // our own timer repeats; the OS's autorepeat is ignored
    startHold(cmd, "key:" + ev.code);
  });
  window.addEventListener("keyup", (ev) => {
    if (state.heldBy === "key:" + ev.code) stopHold(true, true);
  });
  // Losing the page (app switch, screen off) must never leave a command held.
  window.addEventListener("blur", () => stopHold(true));
  document.addEventListener("visibilitychange", () => { if (document.hidden) stopHold(true); });

  // ------------------------------------------------------------------ buttons

  // STOP is written to the socket whenever one is open, lost link or not (it then goes out the
  // moment the link returns), with a ping after it whose pong proves it arrived. Until then
  // the button says STOP NOT SENT while the link is down, and a new socket sends it first.
  function sendStop() {
    if (!send({ type: "stop" })) {
      link.stopUnsendable();
    } else if (link.stopSent()) {
      ping(performance.now());
    }
  }

  function pressStop() {
    stopHold(false);
    sendStop();
    update({ stopPending: link.stopPending });
  }
  el.stop.addEventListener("pointerdown", (ev) => { ev.preventDefault(); pressStop(); });
  el.stop.addEventListener("click", (ev) => { if (ev.detail === 0) pressStop(); });
  el.reset.addEventListener("click", () => send({ type: "reset" }));
  el.claim.addEventListener("click", () => send({ type: "claim" }));
  el.untaught.addEventListener("click", () => update({ untaughtSeen: Number(el.untaught.dataset.total) }));
  el.undo.addEventListener("click", () => send({ type: "undo", seconds: Number(el.undo.dataset.seconds) }));
  el.review.addEventListener("click", () => {
    update({ review: !state.review });
    if (state.review) askCases(true);
  });
  el.caseGrid.addEventListener("click", (ev) => {
    const b = ev.target.closest("button");
    if (b && b.dataset.serial) {
      send({ type: "exclude", serial: Number(b.dataset.serial), excluded: b.dataset.excluded !== "true" });
    }
  });
  // Clear cases, Clear road, Fresh lineage: the first tap asks, a second within CONFIRM_MS does it.
  for (const b of el.confirms) {
    b.addEventListener("click", () => {
      const action = b.dataset.action;
      clearTimeout(io.confirmTimer);
      if (state.confirm !== action) {
        update({ confirm: action });
        io.confirmTimer = setTimeout(() => update({ confirm: null }), CONFIRM_MS);
        return;
      }
      update({ confirm: null });
      if (action === "clear_cases") send({ type: "clear", what: "cases" });
      else if (action === "clear_road") send({ type: "clear", what: "road" });
      else send({ type: "fresh_lineage" });
    });
  }
  el.boxesList.addEventListener("click", (ev) => {
    const b = ev.target.closest("button");
    if (b && b.dataset.action) send({ type: b.dataset.action, address: b.dataset.address });
  });
  for (const b of el.modes) {
    b.addEventListener("click", () => { stopHold(true); send({ type: "mode", mode: b.dataset.mode }); });
  }
  window.addEventListener("resize", () => render(state));

  // In --sim the daemon offers "put-back": a button below the page (never near STOP) that puts
  // the simulated rover back at the start of its track, as a hand does with the real one.
  fetch("actions", { cache: "no-store" })
    .then((r) => (r.ok ? r.json() : { actions: [] }))
    .then((offer) => {
      const hint = document.querySelector(".hint");
      if (!hint || !(offer.actions || []).includes("put-back")) return;
      const b = document.createElement("button");
      b.type = "button";
      b.id = "btn-put-back";
      b.textContent = "Put the rover back";
      b.title = "simulator: the rover back at the start of its track, wheels stopped";
      b.addEventListener("click", () => {
        b.disabled = true;
        fetch("action/put-back", { method: "POST" })
          .catch(() => {})
          .finally(() => { b.disabled = false; });
      });
      hint.after(b);
    })
    .catch(() => {});

  draw();
  connect();
})();
