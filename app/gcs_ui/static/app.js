// TU-3 Follow ground-station view. No framework, no external assets.
//
// Two loops: the preview loop asks for the next JPEG only after drawing the last one (long-poll, so a
// slow link skips frames instead of queueing them), and the state loop polls /api/state. Overlays are
// drawn on the canvas in the vehicle's frame coordinates, scaled to the preview picture.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const canvas = $("view");
  const ctx = canvas.getContext("2d");
  const viewer = Math.random().toString(36).slice(2) + Date.now().toString(36);
  const STATE_PERIOD_MS = 150;
  const MIN_DRAG_PX = 6; // a shorter drag is a click: follow a point

  let session = null; // per-page unlock id, memory only
  let serverInstance = null; // first part of the epoch; changes when the server restarts
  let state = null; // last /api/state
  let serverUp = true;
  let picture = null; // ImageBitmap of the newest preview
  let pictureTrack = null; // the track message of the frame in `picture` (null: unknown)
  let pictureEpoch = null; // the vehicle epoch `picture` belongs to: a box drawn on it carries this
  let seq = 0;
  let frames = 0;
  let drag = null; // {x0, y0, x1, y1, epoch, frameSize} in canvas pixels while the operator draws

  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  const fmt = (v, digits, unit) => (v === null || v === undefined ? "—" : v.toFixed(digits) + (unit || ""));

  // ------------------------------------------------------------------ coordinates
  function frameSize() {
    if (state && state.frame_size) return state.frame_size;
    return [canvas.width, canvas.height];
  }
  function canvasToFrame(cx, cy) {
    const [fw, fh] = frameSize();
    return [(cx * fw) / canvas.width, (cy * fh) / canvas.height];
  }
  function frameToCanvas(fx, fy) {
    const [fw, fh] = frameSize();
    return [(fx * canvas.width) / fw, (fy * canvas.height) / fh];
  }
  function eventToCanvas(ev) {
    const r = canvas.getBoundingClientRect();
    const x = ((ev.clientX - r.left) * canvas.width) / r.width;
    const y = ((ev.clientY - r.top) * canvas.height) / r.height;
    return [Math.min(Math.max(x, 0), canvas.width), Math.min(Math.max(y, 0), canvas.height)];
  }

  // ------------------------------------------------------------------ drawing
  const STATE_COLOURS = { ENGAGED: "#5ee36a", COASTING: "#f2c14e", LOST: "#ff6b6b", HOLD: "#ff6b6b" };

  function draw() {
    ctx.fillStyle = "#000";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (picture) {
      ctx.drawImage(picture, 0, 0, canvas.width, canvas.height);
      if (state && !state.alive) {
        ctx.fillStyle = "rgba(0,0,0,0.55)"; // an old picture: dim it so nobody mistakes it for live
        ctx.fillRect(0, 0, canvas.width, canvas.height);
      }
    } else {
      ctx.fillStyle = "#9aa0a6";
      ctx.font = "20px system-ui, sans-serif";
      ctx.fillText("waiting for the preview…", 20, 40);
    }
    // The box is the one of the frame on screen, so it sits on the target even when the camera swings.
    const track = state && state.alive ? pictureTrack || state.track : null;
    const vstate = state ? state.state : null;
    if (track && track.box && track.present !== false) {
      const [x, y] = frameToCanvas(track.box[0], track.box[1]);
      const [x2, y2] = frameToCanvas(track.box[0] + track.box[2], track.box[1] + track.box[3]);
      const colour = STATE_COLOURS[vstate] || "#8ab4f8";
      ctx.lineWidth = 3;
      ctx.strokeStyle = colour;
      ctx.strokeRect(x, y, x2 - x, y2 - y);
      const label = `${vstate || "?"} ${fmt(track.score, 2)}`;
      ctx.font = "bold 16px system-ui, sans-serif";
      const w = ctx.measureText(label).width + 10;
      ctx.fillStyle = colour;
      ctx.fillRect(x, Math.max(0, y - 22), w, 22);
      ctx.fillStyle = "#000";
      ctx.fillText(label, x + 5, Math.max(16, y - 6));
    }
    // top-left: state and objectness; bottom: the last stop reason
    ctx.font = "bold 18px system-ui, sans-serif";
    ctx.fillStyle = "rgba(0,0,0,0.6)";
    ctx.fillRect(0, 0, 300, 30);
    ctx.fillStyle = STATE_COLOURS[vstate] || "#e8eaed";
    const score = track ? fmt(track.score, 2) : "—";
    ctx.fillText(`${vstate || "no state"}  objectness ${score}`, 8, 21);
    if (state && state.last_stop) {
      ctx.fillStyle = "rgba(0,0,0,0.6)";
      ctx.fillRect(0, canvas.height - 28, canvas.width, 28);
      ctx.fillStyle = "#f2c14e";
      ctx.font = "15px system-ui, sans-serif";
      ctx.fillText(`last stop: ${state.last_stop}`, 8, canvas.height - 9);
    }
    if (drag) {
      ctx.setLineDash([6, 4]);
      ctx.lineWidth = 2;
      ctx.strokeStyle = "#8ab4f8";
      ctx.strokeRect(drag.x0, drag.y0, drag.x1 - drag.x0, drag.y1 - drag.y0);
      ctx.setLineDash([]);
    }
  }

  // ------------------------------------------------------------------ preview loop
  async function previewLoop() {
    for (;;) {
      try {
        const r = await fetch(`/api/preview?after=${seq}&viewer=${viewer}`, { cache: "no-store" });
        if (r.status === 200) {
          seq = Number(r.headers.get("X-Seq")) || seq + 1;
          const bitmap = await createImageBitmap(await r.blob());
          if (picture) picture.close();
          picture = bitmap;
          pictureEpoch = r.headers.get("X-Epoch");
          try {
            pictureTrack = JSON.parse(r.headers.get("X-Track") || "null");
          } catch (e) {
            pictureTrack = null;
          }
          if (canvas.width !== bitmap.width || canvas.height !== bitmap.height) {
            canvas.width = bitmap.width;
            canvas.height = bitmap.height;
          }
          frames += 1;
          draw();
        } else if (r.status !== 204) {
          await sleep(500);
        }
      } catch (e) {
        await sleep(1000); // server gone: the state loop shows it
      }
    }
  }

  // ------------------------------------------------------------------ state loop
  function pill(id, text, level) {
    const el = $(id);
    el.textContent = text;
    el.className = "pill " + (level || "");
  }

  function showBanner(text) {
    const b = $("banner");
    b.textContent = text || "";
    b.classList.toggle("hidden", !text);
  }

  function render() {
    if (!serverUp) {
      showBanner("ground-station server not reachable");
      return;
    }
    const s = state;
    $("vehicle-id").textContent = "· vehicle " + s.vehicle;
    if (!s.alive) {
      showBanner(
        s.heard_age === null
          ? `vehicle ${s.vehicle} not heard yet`
          : `no data from vehicle ${s.vehicle} for ${s.heard_age.toFixed(1)} s`
      );
    } else showBanner("");
    const st = s.status || {};
    const linkAge = st.link_age ?? st.heartbeat_age;
    pill("h-link", s.alive ? `vehicle ${fmt(s.heard_age, 1, " s")} ago` : "vehicle gone", s.alive ? "ok" : "bad");
    if (!s.alive) pill("h-mode", `${st.mode || "mode ?"} (stale: vehicle silent)`, "bad");
    else if (linkAge !== undefined && linkAge !== null)
      pill("h-mode", `${st.mode || "?"} ${st.armed ? "armed" : "disarmed"} · autopilot ${fmt(linkAge, 1, " s")}`,
        linkAge < 2 ? "ok" : "bad");
    else pill("h-mode", `${st.mode || "mode ?"} ${st.armed === undefined ? "" : st.armed ? "armed" : "disarmed"}`);
    const t = s.track || {};
    const fps = t.fps ?? st.fps;
    pill("h-fps", `tracker ${fmt(fps, 1)} fps`, fps === null || fps === undefined ? "" : fps >= 10 ? "ok" : "warn");
    const lat = t.latency;
    pill("h-latency", `latency ${lat === null || lat === undefined ? "—" : (lat * 1000).toFixed(0) + " ms"}`,
      lat === null || lat === undefined ? "" : lat < 0.15 ? "ok" : "warn");
    pill("h-preview", `preview ${fmt(s.preview_fps, 1)} fps`, s.preview_age !== null && s.preview_age < 2 ? "ok" : "warn");
    pill("h-viewers", `viewers ${s.viewers}`);
    if (!s.alive) for (const id of ["h-fps", "h-latency", "h-preview"]) $(id).className = "pill stale";
    const stateEl = $("state");
    stateEl.textContent = s.state || "—";
    stateEl.className = "state " + (s.state || "");
    $("reason").textContent = (s.track && s.track.reason) || st.reason || "—";
    $("score").textContent = s.track ? fmt(s.track.score, 2) : "—";
    $("last-stop").textContent = s.last_stop || "—";
    const locked = session === null;
    $("lock").textContent = locked ? "locked: view only" : "unlocked";
    $("lock").className = locked ? "locked" : "unlocked";
    $("stop").disabled = locked;
  }

  async function stateLoop() {
    for (;;) {
      try {
        const r = await fetch("/api/state", { cache: "no-store" });
        state = await r.json();
        serverUp = true;
        const instance = state.epoch.split("-")[0];
        if (serverInstance !== null && instance !== serverInstance && session !== null) {
          session = null;
          message("notsent", "the ground-station server restarted: unlock this page again");
        }
        serverInstance = instance;
      } catch (e) {
        serverUp = false;
      }
      if (state || !serverUp) render();
      draw();
      await sleep(STATE_PERIOD_MS);
    }
  }

  // ------------------------------------------------------------------ commands
  const log = [];
  function message(kind, text) {
    const el = $("message");
    el.textContent = text;
    el.className = "message " + kind;
    log.unshift(`${new Date().toLocaleTimeString()} ${text}`);
    log.length = Math.min(log.length, 30);
    const ol = $("log");
    ol.replaceChildren(...log.map((line) => Object.assign(document.createElement("li"), { textContent: line })));
  }

  async function post(path, body) {
    const r = await fetch(path, {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify(body),
    });
    return [r.status, await r.json()];
  }

  async function command(body) {
    if (session === null) {
      message("notsent", "not sent: this page is view-only; unlock it with the operator token first");
      return;
    }
    try {
      // A stop is retried while the view is busy (503) or unreachable, for 5 s: the server keeps slots
      // that serve only a stop, and frees one within a second from clients that hold them.
      let status, res;
      for (let tries = body.cmd === "stop" ? 20 : 1; ; tries--) {
        try {
          [status, res] = await post("/api/cmd", { ...body, session });
          if (status !== 503 || tries <= 1) break;
        } catch (e) {
          if (tries <= 1) throw e;
        }
        message("notsent", `${body.cmd}: the view is busy, trying again`);
        await sleep(250);
      }
      const what = res.cmd || body.cmd;
      if (!res.sent) message("notsent", `${what} not sent: ${res.reason}`);
      else if (res.accepted) message("accepted", `${what} accepted by the vehicle${res.reason ? ": " + res.reason : ""}`);
      else message("rejected", `${what} rejected: ${res.reason || "no reason given"}`);
      if (!res.sent && /unlock/.test(res.reason || "")) session = null;
    } catch (e) {
      message("notsent", `${body.cmd} not sent: ground-station server not reachable`);
    }
  }

  function follow(d) {
    const dx = Math.abs(d.x1 - d.x0);
    const dy = Math.abs(d.y1 - d.y0);
    const base = { cmd: "follow", epoch: d.epoch, frame_size: d.frameSize };
    if (dx < MIN_DRAG_PX && dy < MIN_DRAG_PX) {
      const [px, py] = canvasToFrame(d.x1, d.y1);
      return command({ ...base, point: [px, py] });
    }
    const [fx0, fy0] = canvasToFrame(Math.min(d.x0, d.x1), Math.min(d.y0, d.y1));
    const [fx1, fy1] = canvasToFrame(Math.max(d.x0, d.x1), Math.max(d.y0, d.y1));
    return command({ ...base, bbox: [fx0, fy0, fx1 - fx0, fy1 - fy0] });
  }

  canvas.addEventListener("pointerdown", (ev) => {
    const [x, y] = eventToCanvas(ev);
    // remember which picture (epoch) and frame size the box is drawn on: a reconnect makes it stale
    const epoch = picture ? pictureEpoch : state ? state.epoch : null;
    drag = { x0: x, y0: y, x1: x, y1: y, epoch, frameSize: state ? state.frame_size : null };
    canvas.setPointerCapture(ev.pointerId);
  });
  canvas.addEventListener("pointermove", (ev) => {
    if (!drag) return;
    [drag.x1, drag.y1] = eventToCanvas(ev);
    draw();
  });
  canvas.addEventListener("pointerup", (ev) => {
    if (!drag) return;
    [drag.x1, drag.y1] = eventToCanvas(ev);
    const d = drag;
    drag = null;
    draw();
    follow(d);
  });
  canvas.addEventListener("pointercancel", () => {
    drag = null;
    draw();
  });

  $("stop").addEventListener("click", () => command({ cmd: "stop" }));
  document.addEventListener("keydown", (ev) => {
    if (ev.key === "Escape" && document.activeElement !== $("token")) command({ cmd: "stop" });
  });

  $("unlock-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    try {
      const [status, res] = await post("/api/unlock", { token: $("token").value });
      if (status === 200 && res.ok) {
        session = res.session;
        message("accepted", "unlocked: this page can now start and stop a follow");
      } else message("rejected", res.reason || "unlock refused");
    } catch (e) {
      message("notsent", "unlock failed: ground-station server not reachable");
    }
    $("token").value = "";
    if (state) render();
  });

  // For tests and debugging from the console: read-only views of what the page shows.
  window.tu3 = {
    get frames() { return frames; },
    get state() { return state; },
    get pictureTrack() { return pictureTrack; },
    get unlocked() { return session !== null; },
    frameToClient(fx, fy) {
      const [cx, cy] = frameToCanvas(fx, fy);
      const r = canvas.getBoundingClientRect();
      return [r.left + (cx * r.width) / canvas.width, r.top + (cy * r.height) / canvas.height];
    },
  };

  draw();
  previewLoop();
  stateLoop();
})();
