// The herdsman operator console: a live map of the group, its health, the loop's timing,
// commands and navigation sliders. The emergency stop is in index.html on its own.
"use strict";

(function () {
  const hashToken = new URLSearchParams(location.hash.slice(1)).get("token");
  if (hashToken) {
    sessionStorage.setItem("herdsman-token", hashToken);
    history.replaceState(null, "", location.pathname);  // keep the token out of the address bar
  }
  const token = sessionStorage.getItem("herdsman-token") || "";
  const TRAIL_POINTS = 120;
  const canvas = document.getElementById("map");
  const context = canvas.getContext("2d");
  const message = document.getElementById("message");
  const view = {scale: 1, x: 0, y: 0, fitted: false};
  let course = null;
  let latest = null;
  let trails = [];
  let status = null;

  function headers() {
    const h = {"Content-Type": "application/json"};
    if (token) { h["Authorization"] = "Bearer " + token; }
    return h;
  }

  async function call(method, path, body) {
    const response = await fetch(path, {method: method, headers: headers(), body: body === undefined ? undefined : JSON.stringify(body)});
    let data = null;
    try { data = await response.json(); } catch (e) { data = null; }
    if (!response.ok) {
      let text = (data && data.detail) ? data.detail : "HTTP " + response.status;
      if (typeof text !== "string") { text = JSON.stringify(text); }
      if (data && data.problems) { text = data.problems.map(p => p.key + ": " + p.message).join("\n"); }
      throw new Error(text);
    }
    return data;
  }

  function say(text, ok) {
    message.textContent = text;
    message.className = ok ? "message ok" : "message";
  }

  // --- map ---------------------------------------------------------------------------------

  function fit() {
    const points = course.left_edge_m.concat(course.right_edge_m, course.centre_m);
    let minX = Infinity, minY = Infinity, maxX = -Infinity, maxY = -Infinity;
    for (const [x, y] of points) {
      minX = Math.min(minX, x); minY = Math.min(minY, y); maxX = Math.max(maxX, x); maxY = Math.max(maxY, y);
    }
    const margin = 1.0;
    const scale = Math.min(canvas.width / (maxX - minX + 2 * margin), canvas.height / (maxY - minY + 2 * margin));
    view.scale = scale;
    view.x = canvas.width / 2 - scale * (minX + maxX) / 2;
    view.y = canvas.height / 2 + scale * (minY + maxY) / 2;
    view.fitted = true;
  }

  function toScreen(x, y) { return [view.x + view.scale * x, view.y - view.scale * y]; }

  function polyline(points, close) {
    if (!points.length) { return; }
    context.beginPath();
    const [sx, sy] = toScreen(points[0][0], points[0][1]);
    context.moveTo(sx, sy);
    for (let i = 1; i < points.length; i++) {
      const [px, py] = toScreen(points[i][0], points[i][1]);
      context.lineTo(px, py);
    }
    if (close) { context.closePath(); }
  }

  const GROUP_COLOURS = ["#2a6fdb", "#8e44ad", "#16a085", "#d35400", "#2c3e50", "#c0392b"];
  const groups = {};
  function groupColour(group) {
    if (!(group in groups)) { groups[group] = GROUP_COLOURS[Object.keys(groups).length % GROUP_COLOURS.length]; }
    return groups[group];
  }

  function draw() {
    context.clearRect(0, 0, canvas.width, canvas.height);
    if (!course) { return; }
    if (!view.fitted) { fit(); }
    context.lineWidth = 1;
    context.strokeStyle = "#9aa3b5";
    polyline(course.left_edge_m, course.closed); context.stroke();
    polyline(course.right_edge_m, course.closed); context.stroke();
    context.setLineDash([6, 6]);
    context.strokeStyle = "#c5cad6";
    polyline(course.centre_m, course.closed); context.stroke();
    context.setLineDash([]);
    context.fillStyle = "#7f8796";
    for (const c of course.circles) {
      const [cx, cy] = toScreen(c.x_m, c.y_m);
      context.beginPath(); context.arc(cx, cy, c.r_m * view.scale, 0, 2 * Math.PI); context.fill();
    }
    for (const p of course.polygons) { polyline(p.vertices_m, true); context.fill(); }
    if (!latest || !latest.x_m) { return; }
    for (let i = 0; i < latest.x_m.length; i++) {
      const robot = course.robots[i] || {group: "", radius_m: 0.2};
      const colour = groupColour(robot.group);
      context.strokeStyle = colour + "66";
      polyline(trails[i] || [], false); context.stroke();
      const [rx, ry] = toScreen(latest.x_m[i], latest.y_m[i]);
      const radius = Math.max(3, robot.radius_m * view.scale);
      const health = latest.health[i];
      context.fillStyle = health === "ok" ? colour : (health === "stale" ? "#e3a008" : "#d1141b");
      context.beginPath(); context.arc(rx, ry, radius, 0, 2 * Math.PI); context.fill();
      const yaw = latest.yaw_rad[i];
      context.strokeStyle = "#000";
      context.beginPath(); context.moveTo(rx, ry);
      context.lineTo(rx + 2 * radius * Math.cos(yaw), ry - 2 * radius * Math.sin(yaw)); context.stroke();
    }
    for (const c of latest.characters || []) {
      const [cx, cy] = toScreen(c.x_m, c.y_m);
      context.fillStyle = c.operated ? "#c0392b" : "#e67e22";
      context.beginPath(); context.arc(cx, cy, Math.max(4, c.r_m * view.scale), 0, 2 * Math.PI); context.fill();
      context.fillStyle = "#1d1f23";
      context.fillText(c.name, cx + Math.max(4, c.r_m * view.scale) + 2, cy - 2);
    }
  }

  function onState(state) {
    latest = state;
    if (!state.x_m) { return; }
    for (let i = 0; i < state.x_m.length; i++) {
      const trail = trails[i] || (trails[i] = []);
      trail.push([state.x_m[i], state.y_m[i]]);
      if (trail.length > TRAIL_POINTS) { trail.shift(); }
    }
    document.getElementById("mode").textContent = state.mode + (state.emergency_stop ? ": " + state.emergency_stop : "");
    document.getElementById("mode").className = "mode " + state.mode;
    canvas.dataset.time = state.time_s;
    canvas.dataset.version = state.version;
    requestAnimationFrame(draw);
  }

  let dragging = null;
  canvas.addEventListener("mousedown", e => { dragging = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", () => { dragging = null; });
  window.addEventListener("mousemove", e => {
    if (!dragging) { return; }
    const ratio = canvas.width / canvas.clientWidth;
    view.x += (e.clientX - dragging[0]) * ratio; view.y += (e.clientY - dragging[1]) * ratio;
    dragging = [e.clientX, e.clientY];
    draw();
  });
  canvas.addEventListener("wheel", e => {
    e.preventDefault();
    const ratio = canvas.width / canvas.clientWidth;
    const mx = e.offsetX * ratio, my = e.offsetY * ratio;
    const factor = e.deltaY < 0 ? 1.2 : 1 / 1.2;
    view.x = mx - (mx - view.x) * factor; view.y = my - (my - view.y) * factor; view.scale *= factor;
    draw();
  }, {passive: false});

  // --- stream, with polling as the fallback --------------------------------------------------

  function connect() {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    const query = token ? "?token=" + encodeURIComponent(token) : "";
    const socket = new WebSocket(scheme + "//" + location.host + "/api/stream" + query);
    socket.onmessage = event => onState(JSON.parse(event.data));
    socket.onclose = () => { setTimeout(connect, 1000); };
  }

  // --- status, robots, events ----------------------------------------------------------------

  function cell(row, text, cls) {
    const td = row.insertCell(); td.textContent = text; if (cls) { td.className = cls; } return td;
  }

  async function refresh() {
    try {
      status = await call("GET", "/api/status");
      document.getElementById("team").textContent = status.team + " — " + status.backend + " — " + status.course;
      const loop = status.loop;
      const rows = [
        ["period p50 / p99 / max", loop.period_p50_ms.toFixed(2) + " / " + loop.period_p99_ms.toFixed(2) + " / " + loop.period_max_ms.toFixed(1) + " ms"],
        ["target period", loop.target_period_ms.toFixed(2) + " ms"],
        ["compute p50 / p99", loop.compute_p50_ms.toFixed(2) + " / " + loop.compute_p99_ms.toFixed(2) + " ms"],
        ["overruns / missed", loop.overruns + " / " + loop.missed_cycles],
        ["cycles", String(loop.cycles)],
      ];
      for (const [name, bus] of Object.entries(status.buses)) {
        rows.push(["bus " + name, bus.connected ? "connected, cycle " + (1000 * bus.cycle_s).toFixed(1) + " ms" : "lost: " + bus.cause]);
      }
      const body = document.querySelector("#loop tbody");
      body.replaceChildren();
      for (const [name, value] of rows) { const row = body.insertRow(); cell(row, name); cell(row, value); }
      const speed = document.getElementById("speed"), spacing = document.getElementById("spacing");
      if (document.activeElement !== speed) { speed.value = status.navigation.nominal_speed_m_s; }
      if (document.activeElement !== spacing) { spacing.value = status.navigation.herding.spacing_m; }
      document.getElementById("speed-value").textContent = Number(speed.value).toFixed(2);
      document.getElementById("spacing-value").textContent = Number(spacing.value).toFixed(1);
      const robots = await call("GET", "/api/robots");
      // The slider reaches the fastest robot type's top speed, no further.
      speed.max = Math.max(...robots.map(robot => robot.max_speed_m_s));
      const table = document.querySelector("#robots tbody");
      table.replaceChildren();
      for (const robot of robots) {
        const row = table.insertRow();
        cell(row, robot.name); cell(row, robot.health, "health-" + robot.health);
        cell(row, robot.reason || robot.last_fault);
      }
      const events = await call("GET", "/api/events");
      const list = document.getElementById("events");
      list.replaceChildren();
      for (const event of events.slice(-30).reverse()) {
        const item = document.createElement("li");
        item.textContent = (event.time_s === null ? "" : "t=" + event.time_s.toFixed(1) + " s ") + event.kind + ": " + event.message;
        list.appendChild(item);
      }
    } catch (e) {
      say(String(e.message || e));
    }
  }

  async function command(path, body) {
    try {
      const result = await call("POST", path, body);
      say(path.replace("/api/", "") + ": " + result.mode, true);
    } catch (e) {
      say(String(e.message || e));
    }
    refresh();
  }

  document.getElementById("arm").onclick = () => command("/api/arm", {override_gate: document.getElementById("override").checked, operator: "console"});
  document.getElementById("stop").onclick = () => command("/api/stop", {operator: "console"});
  document.getElementById("rearm").onclick = () => command("/api/rearm", {operator: "console"});

  async function setParameter(navigation) {
    try {
      const result = await call("PATCH", "/api/parameters", {navigation: navigation, operator: "console"});
      say(result.clamped.length ? result.clamped.join("\n") : "parameters changed", !result.clamped.length);
    } catch (e) {
      say(String(e.message || e));
    }
    refresh();
  }
  const speed = document.getElementById("speed");
  speed.oninput = () => { document.getElementById("speed-value").textContent = Number(speed.value).toFixed(2); };
  speed.onchange = () => setParameter({nominal_speed_m_s: Number(speed.value)});
  const spacing = document.getElementById("spacing");
  spacing.oninput = () => { document.getElementById("spacing-value").textContent = Number(spacing.value).toFixed(1); };
  spacing.onchange = () => setParameter({herding: {spacing_m: Number(spacing.value)}});

  // --- driving a character --------------------------------------------------------------------

  let characters = [];
  const held = new Set();
  const KEYS = {
    ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [-1, 0], ArrowRight: [1, 0],
    w: [0, 1], s: [0, -1], a: [-1, 0], d: [1, 0],
  };
  const select = document.getElementById("character");

  function driven() { return characters.find(c => c.name === select.value); }

  async function drive(body) {
    const character = driven();
    if (!character) { return; }
    try {
      await call("POST", "/api/characters/" + encodeURIComponent(character.name), Object.assign({operator: "console"}, body));
    } catch (e) {
      say(String(e.message || e));
    }
  }

  function sendHeld() {
    const character = driven();
    if (!character) { return; }
    let x = 0, y = 0;
    for (const key of held) { x += KEYS[key][0]; y += KEYS[key][1]; }
    const norm = Math.hypot(x, y);
    const speed = norm > 0 ? character.speed_m_s / norm : 0;
    drive({velocity_xy_m_s: [x * speed, y * speed]});
  }

  function keyName(event) { return event.key.length === 1 ? event.key.toLowerCase() : event.key; }
  document.addEventListener("keydown", event => {
    const key = keyName(event);
    if (!(key in KEYS) || event.target.tagName === "INPUT" || event.target.tagName === "SELECT") { return; }
    event.preventDefault();
    if (!held.has(key)) { held.add(key); sendHeld(); }
  });
  document.addEventListener("keyup", event => {
    const key = keyName(event);
    if (held.delete(key)) { sendHeld(); }
  });
  canvas.addEventListener("click", event => {
    if (!event.shiftKey) { return; }
    const ratio = canvas.width / canvas.clientWidth;
    const sx = event.offsetX * ratio, sy = event.offsetY * ratio;
    drive({target_xy_m: [(sx - view.x) / view.scale, (view.y - sy) / view.scale]});
  });

  call("GET", "/api/characters").then(list => {
    characters = list;
    if (!list.length) { return; }
    document.getElementById("characters-section").hidden = false;
    for (const character of list) {
      const option = document.createElement("option");
      option.value = character.name; option.textContent = character.name;
      select.appendChild(option);
    }
    const herder = list.find(c => c.name === "herder");
    select.value = herder ? herder.name : list[0].name;
  }).catch(e => say(String(e.message || e)));

  call("GET", "/api/course").then(data => {
    course = data;
    trails = course.robots.map(() => []);
    draw();
    connect();
  }).catch(e => say(String(e.message || e)));
  refresh();
  setInterval(refresh, 1000);
})();
