// mmsense live monitor: renders the state the server pushes over Server-Sent Events.
// No library: text panels, <img> for the charts matplotlib draws, a <canvas> for the spectrum.
"use strict";
(function () {
  const token = new URLSearchParams(location.search).get("token");
  const q = (extra) => {
    const p = new URLSearchParams(extra || {});
    if (token) p.set("token", token);
    const s = p.toString();
    return s ? "?" + s : "";
  };
  const $ = (id) => document.getElementById(id);
  let state = {};

  function fmtS(s) {
    if (s === null || s === undefined) return "-";
    s = Math.round(s);
    const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), x = s % 60;
    return h ? `${h} h ${String(m).padStart(2, "0")} min` : m ? `${m} min ${String(x).padStart(2, "0")} s` : `${x} s`;
  }
  function fmtV(k, v) {
    if (typeof v === "number") {
      if (k.endsWith("_hz")) return Math.abs(v) >= 1e9 ? (v / 1e9).toFixed(4) + " GHz" : (v / 1e6).toFixed(3) + " MHz";
      if (k.endsWith("_deg")) return v.toFixed(1) + "°";
      if (k.endsWith("_dbm")) return v.toFixed(1) + " dBm";
      if (k.endsWith("_db")) return v.toFixed(1) + " dB";
      if (k.endsWith("_s")) return v.toFixed(3) + " s";
      return String(v);
    }
    if (Array.isArray(v)) return "[" + v.map((x) => fmtV(k, x)).join(", ") + "]";
    return String(v);
  }

  function renderProgress() {
    const p = state.progress || {};
    const total = p.total || 0, done = p.done || 0, skipped = p.skipped || 0;
    $("progress-text").textContent = `${done} / ${total} captures` + (skipped ? `, ${skipped} skipped` : "");
    $("progress-bar").style.width = total ? `${(100 * (done + skipped)) / total}%` : "0";
    $("eta").textContent = "ETA " + (state.status === "running" ? fmtS(p.eta_s) : "-");
    $("rate").textContent = `${(p.rate_mb_s || 0).toFixed(1)} MB/s`;
    $("fault-count").textContent = `${state.fault_count || 0} faults, ${state.recoveries || 0} recovered`;
  }
  function renderStatus() {
    const s = $("status");
    s.textContent = state.status || "waiting";
    s.className = "badge " + (state.status || "");
    const c = state.campaign || {};
    if (c.name) $("title").textContent = `${c.name} (${c.kind})`;
    if (c.kind) {  // monostatic: range-angle charts; bistatic: the sweeps' RSRP matrices
      const mono = c.kind === "monostatic";
      $("chart").hidden = !mono;
      $("rsrp").hidden = mono;
      if (!mono && (state.rsrp || {}).version === undefined) $("chart-title").textContent = "RSRP matrix";
    }
    const src = state.source || {};
    const conn = $("connection");
    if (src.mode === "replay") { conn.textContent = "replay of " + src.run_dir; conn.className = "badge"; }
    else { conn.textContent = src.connected ? "live" : "stale"; conn.className = "badge " + (src.connected ? "live" : "stale"); }
  }
  function renderStep() {
    const st = state.step || {};
    $("step").textContent = st.describe ? `${st.step}: ${st.describe}` : "-";
  }
  function renderInstruments() {
    const body = $("instruments").tBodies[0];
    body.textContent = "";
    const roles = state.instruments || {};
    for (const role of Object.keys(roles).sort()) {
      const tr = body.insertRow();
      tr.dataset.role = role;
      tr.insertCell().textContent = role;
      const cell = tr.insertCell();
      const v = roles[role];
      if ("rf_on" in v) {
        const b = document.createElement("span");
        b.className = "rf " + (v.rf_on ? "rf-on" : "rf-off");
        b.textContent = v.rf_on ? "RF on" : "RF off";
        cell.appendChild(b);
        cell.append(" ");
      }
      cell.append(Object.keys(v).filter((k) => k !== "rf_on").map((k) => `${k} ${fmtV(k, v[k])}`).join(", "));
    }
  }
  function renderFaults() {
    const ol = $("faults");
    ol.textContent = "";
    for (const f of (state.faults || []).slice().reverse()) {
      const li = document.createElement("li");
      li.className = f.type;
      const t = f.time ? new Date(f.time * 1000).toLocaleTimeString() : "";
      if (f.type === "fault") {
        const e = f.error || {};
        li.textContent = `${t} fault (${f.action}) ${f.step} ${f.capture_id || ""} attempt ${f.attempt}: ${e.type}: ${e.instrument}: ${e.message}`;
      } else if (f.type === "recovered") {
        li.textContent = `${t} recovered ${f.step} ${f.capture_id || ""} after ${f.attempts} attempt(s)`;
      } else if (f.type === "skip") {
        li.textContent = `${t} skipped ${f.capture_id}`;
      } else {
        li.textContent = `${t} ${f.type}: ${JSON.stringify(f.problems || f)}`;
      }
      ol.appendChild(li);
    }
  }
  function renderSpectrum() {
    const s = state.spectrum || {};
    const cap = state.last_capture || {};
    $("power").textContent = s.capture_id
      ? `${s.capture_id}: ${s.power_db.toFixed(1)} ${s.unit}, ${s.samples} samples`
      : cap.capture_id ? cap.capture_id : "-";
    const cv = $("spectrum"), g = cv.getContext("2d");
    g.clearRect(0, 0, cv.width, cv.height);
    if (!s.psd_db || !s.psd_db.length) return;
    const y = s.psd_db.map((v) => v + (s.psd_offset_db || 0));
    const lo = Math.min(...y), hi = Math.max(...y), span = hi - lo || 1;
    const f = s.freq_offset_hz, f0 = f[0], f1 = f[f.length - 1] || 1;
    g.strokeStyle = "#2b5ea8"; g.lineWidth = 1.2; g.beginPath();
    y.forEach((v, i) => {
      const px = ((f[i] - f0) / (f1 - f0 || 1)) * (cv.width - 10) + 5;
      const py = cv.height - 18 - ((v - lo) / span) * (cv.height - 30);
      i ? g.lineTo(px, py) : g.moveTo(px, py);
    });
    g.stroke();
    g.fillStyle = "#444"; g.font = "11px sans-serif";
    g.fillText(`${hi.toFixed(0)} ${s.unit}/bin`, 5, 11);
    g.fillText(`${lo.toFixed(0)}`, 5, cv.height - 20);
    const c = s.centre_hz / 1e9;
    g.fillText(`${(c + f0 / 1e9).toFixed(3)} GHz`, 5, cv.height - 4);
    g.fillText(`${(c + f1 / 1e9).toFixed(3)} GHz`, cv.width - 75, cv.height - 4);
  }
  function renderChart() {
    const c = state.chart || {};
    if (c.version !== undefined) {
      $("chart").src = "chart.png" + q({ v: c.version });
      $("chart").alt = `charts of location ${c.location}`;
      $("chart").dataset.location = c.location;
      $("chart-title").textContent = `Range-angle charts, location ${c.location}` +
        (c.detections !== undefined ? ` (${c.detections} detections)` : "");
    }
  }
  function renderRsrp() {
    const r = state.rsrp || {};
    if (r.version === undefined) return;
    $("rsrp").src = "rsrp.png" + q({ v: r.version });
    $("chart-title").textContent = `RSRP matrix ${r.capture_id || ""}`;
    const ul = $("angles");
    ul.textContent = "";
    for (const a of r.angles || []) {
      const li = document.createElement("li");
      li.textContent = `AoD ${Number(a.aod_deg).toFixed(1)}°, AoA ${Number(a.aoa_deg).toFixed(1)}°, ${Number(a.rsrp_dbm).toFixed(1)} dBm`;
      ul.appendChild(li);
    }
  }
  let floorKey = null;
  function renderFloor() {
    const key = [(state.campaign || {}).run_dir, (state.poses_planned || []).length,
      (state.poses_done || []).length, (state.map_points || []).length].join("/");
    if (key === floorKey || !(state.campaign || {}).run_dir) return;
    floorKey = key;
    $("floorplan").src = "floorplan.png" + q({ k: key });
  }
  function renderCounts() {
    const p = state.publisher || {}, s = state.server || {};
    $("counts").textContent = `seq ${state.seq || 0} · browsers ${s.browsers || 0} · dropped: events ${p.dropped_events || 0}, ` +
      `summaries ${p.dropped_summaries || 0}, charts ${p.dropped_charts || 0}, page patches ${s.dropped_patches || 0}`;
  }
  const renderers = {
    progress: [renderProgress], status: [renderStatus, renderProgress], campaign: [renderStatus, renderFloor],
    source: [renderStatus], step: [renderStep], instruments: [renderInstruments], faults: [renderFaults],
    fault_count: [renderProgress], recoveries: [renderProgress], spectrum: [renderSpectrum],
    last_capture: [renderSpectrum], chart: [renderChart], rsrp: [renderRsrp], poses_done: [renderFloor],
    poses_planned: [renderFloor], map_points: [renderFloor], publisher: [renderCounts], server: [renderCounts],
  };
  function render(keys) {
    const todo = new Set();
    for (const k of keys) for (const f of renderers[k] || []) todo.add(f);
    todo.forEach((f) => f());
  }

  const es = new EventSource("api/events" + q());
  es.addEventListener("snapshot", (e) => { state = JSON.parse(e.data); render(Object.keys(renderers)); });
  es.addEventListener("patch", (e) => { const p = JSON.parse(e.data); Object.assign(state, p); render(Object.keys(p)); });
  es.onerror = () => { const c = $("connection"); c.textContent = "reconnecting"; c.className = "badge stale"; };
})();
