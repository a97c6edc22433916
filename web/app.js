// bouncemap page: sweeps with progress, the live map of one sweep (the coordinator's
// own SVG rendering, the same as the downloads and `bouncemap plot`), hover and click
// for a cell, the job's energy ledger. No framework, nothing from the network but the
// coordinator.
"use strict";

// A token given once as `/?token=…` moves into this tab's session storage and out of
// the address bar (and so out of history, bookmarks and Referer headers). Every
// request sends it in the Authorization header; no URL ever carries it.
const params = new URLSearchParams(location.search);
if (params.get("token")) {
  sessionStorage.setItem("bouncemap-token", params.get("token"));
  params.delete("token");
  const q = params.toString();
  history.replaceState(null, "", location.pathname + (q ? `?${q}` : "") + location.hash);
}
const token = sessionStorage.getItem("bouncemap-token");

function url(path, extra) {
  const q = new URLSearchParams(extra || {}).toString();
  return q ? `${path}${path.includes("?") ? "&" : "?"}${q}` : path;
}

function authFetch(path, opts) {
  const headers = Object.assign({}, (opts && opts.headers) || {});
  if (token) headers["Authorization"] = `Bearer ${token}`;
  return fetch(path, Object.assign({}, opts || {}, { headers }));
}

async function getJSON(path) {
  const r = await authFetch(path);
  if (!r.ok) throw new Error(`${path}: ${r.status}`);
  return r.json();
}

// Downloads: plain links; with a token, a click fetches the file with the header and
// saves it (the link itself carries no token).
function download(a, path, name) {
  a.href = path;
  a.download = name;
  a.onclick = token
    ? async (e) => {
        e.preventDefault();
        const r = await authFetch(path);
        if (!r.ok) return;
        const blobUrl = URL.createObjectURL(await r.blob());
        const tmp = document.createElement("a");
        tmp.href = blobUrl;
        tmp.download = name;
        tmp.click();
        setTimeout(() => URL.revokeObjectURL(blobUrl), 10000);
      }
    : null;
}

const $ = (id) => document.getElementById(id);
let current = null; // selected sweep id
let shownJob = null; // the job whose detail is open (its id is in the address too)
let refreshPending = false;

function fmtEta(s) {
  if (s === null || s === undefined) return "–";
  if (s < 90) return `${Math.round(s)} s`;
  if (s < 5400) return `${Math.round(s / 60)} min`;
  return `${(s / 3600).toFixed(1)} h`;
}

// The collisions that ran: a cancelled sweep's unrun ones are not progress
// (`SweepStatus::collisions_ran`).
function collisionsRan(s) {
  return s.collisions_done - Math.min(s.collisions_cancelled || 0, s.collisions_done);
}

async function loadSweeps() {
  const sweeps = await getJSON("/api/v1/sweeps");
  const body = $("sweep-table").querySelector("tbody");
  body.replaceChildren();
  $("no-sweeps").hidden = sweeps.length > 0;
  for (const s of sweeps) {
    const tr = document.createElement("tr");
    tr.className = "sweep-row" + (s.id === current ? " selected" : "");
    tr.dataset.sweep = s.id;
    const c = s.counts;
    const cells = [
      s.id,
      null,
      null,
      c.leased,
      `${c.queued} / ${c.waiting}`,
      `${c.failed} / ${c.dead}`,
      s.finished ? (s.cancelled ? "cancelled" : "done") : fmtEta(s.eta_s),
    ];
    cells.forEach((v, k) => {
      const td = document.createElement("td");
      if (k === 1) {
        const b = document.createElement("button");
        b.className = "link";
        b.textContent = s.name;
        b.addEventListener("click", () => selectSweep(s.id));
        td.appendChild(b);
      } else if (k === 2) {
        const ran = collisionsRan(s);
        const p = document.createElement("progress");
        p.max = Math.max(1, s.collisions_total);
        p.value = ran;
        p.setAttribute("aria-label", `${ran} of ${s.collisions_total} collisions`);
        td.append(p, ` ${ran}/${s.collisions_total}`);
      } else td.textContent = v;
      tr.appendChild(td);
    });
    tr.addEventListener("click", (e) => {
      if (e.target.tagName !== "BUTTON") selectSweep(s.id);
    });
    body.appendChild(tr);
  }
  return sweeps;
}

async function loadMap() {
  if (current === null) return;
  const id = current;
  // The φ axis in another definition: the same collisions at their aggregates' measured
  // φ (refused until every column's aggregates are built; then the sweep's own axis).
  const phi = $("phi-axis").value;
  // A sweep over sizes: one size pair per figure, chosen below the title.
  const size = $("size-pair").value || "0";
  // What colours the cells: γ (the paper's rule) or each body's fate (docs/collisions.md);
  // the axes (the paper's: v along x), the γ colours and the velocity unit.
  const style = {
    size,
    rule: $("map-rule").value || "gamma",
    layout: $("map-layout").value || "paper",
    colour: $("map-colour").value || "paper",
    units: $("map-units").value || "si",
  };
  // The downloads are the figure as shown.
  const shown = Object.assign({}, style, phi ? { phi } : {});
  for (const [ext, a] of [["svg", "dl-svg"], ["png", "dl-png"], ["pdf", "dl-pdf"]]) {
    download($(a), url(`/api/v1/sweeps/${id}/map.${ext}`, shown), `sweep-${id}-map.${ext}`);
  }
  const fetchSvg = (extra) =>
    authFetch(url(`/api/v1/sweeps/${id}/map.svg`, Object.assign({ interactive: 1 }, style, extra))).then(async (r) => [r.ok, await r.text()]);
  const [[ok, text], status] = await Promise.all([fetchSvg(phi ? { phi } : {}), getJSON(`/api/v1/sweeps/${id}`)]);
  let svg = text;
  $("phi-axis-note").textContent = "";
  if (!ok) {
    try {
      $("phi-axis-note").textContent = JSON.parse(text).error;
    } catch (e) {}
    svg = (await fetchSvg({}))[1];
  }
  if (id !== current) return;
  $("map").innerHTML = svg;
  showSizePairs(status.size_pairs || []);
  const c = status.counts;
  const ran = collisionsRan(status);
  $("sweep-status").textContent =
    (status.cancelled
      ? `cancelled: ${ran} of ${status.collisions_total} collisions ran, ${status.collisions_cancelled || 0} did not; `
      : `${ran} of ${status.collisions_total} collisions done; `) +
    `${c.leased} running, ${c.queued} queued, ${c.waiting} waiting, ${c.failed} failed, ${c.dead} dead` +
    (status.collisions_undecided || status.collisions_inaccurate
      ? `; not decided: ${status.collisions_undecided || 0} undecided, ${status.collisions_inaccurate || 0} inaccurate`
      : "") +
    (status.finished ? "." : `; ETA ${fmtEta(status.eta_s)}.`);
  showWorkers(status.workers || []);
}

// Who holds the sweep's jobs now, and which of them are Slurm tasks (array job and
// index, node): `squeue -j JOB` and `scancel JOB_INDEX` take these.
function showWorkers(workers) {
  const p = $("sweep-workers");
  p.hidden = workers.length === 0;
  const slurmLabel = (t) =>
    `Slurm task ${t.job_id}${t.array_task_id === undefined ? "" : "_" + t.array_task_id}${t.node ? " on " + t.node : ""}`;
  p.textContent =
    "Running on: " +
    workers
      .map((w) => {
        const done = w.progress === undefined ? "" : `, ${Math.round(100 * w.progress)} %`;
        return `${w.worker} (job ${w.job_id}${done}${w.slurm ? ", " + slurmLabel(w.slurm) : ""})`;
      })
      .join("; ") +
    ".";
}

// The size pairs of a sweep over sizes as a choice (hidden for one size); kept while
// the same sweep is shown.
function showSizePairs(pairs) {
  const sel = $("size-pair");
  // Numbered from 0, as `plot --size K`, `status` and `map.svg?size=K` number them.
  const names = pairs.map(([p, t], k) => `${k}: ${p} µm on ${t} µm`);
  if (sel.dataset.names !== names.join("|")) {
    const was = sel.value;
    sel.dataset.names = names.join("|");
    // `all`: one panel per size pair on shared axes, as a paper's figure.
    sel.replaceChildren(...names.map((n, k) => new Option(n, String(k))), new Option("all, side by side", "all"));
    if (was) sel.value = was;
  }
  $("size-pair-label").hidden = pairs.length < 2;
}

// The address names what is shown (`#sweep=ID`, `#sweep=ID&job=JOB` with a cell's
// detail open), so a cell can be shared, bookmarked or linked from a notebook, and a
// reload shows it again.
function hashIds() {
  const h = new URLSearchParams(location.hash.slice(1));
  const n = (k) => (/^\d+$/.test(h.get(k) || "") ? Number(h.get(k)) : null);
  return { sweep: n("sweep"), job: n("job") };
}

function setHash(sweep, job) {
  history.replaceState(null, "", location.pathname + location.search + `#sweep=${sweep}` + (job ? `&job=${job}` : ""));
}

async function selectSweep(id) {
  current = id;
  // Another sweep: its own size pairs (the first drawn until one is chosen).
  $("size-pair").replaceChildren();
  $("size-pair").dataset.names = "";
  const shown = hashIds();
  setHash(id, shown.sweep === id ? shown.job : null);
  $("sweep").hidden = false;
  const sweeps = await loadSweeps();
  const s = sweeps.find((x) => x.id === id);
  $("sweep-title").textContent = s ? `Sweep ${id}: ${s.name} (${s.material})` : `Sweep ${id}`;
  download($("dl-csv"), `/api/v1/sweeps/${id}/results.csv`, `sweep-${id}-results.csv`);
  await loadMap();
}

// Live: refetch (at most twice a second) when an event concerns what is shown.
function scheduleRefresh() {
  if (refreshPending) return;
  refreshPending = true;
  setTimeout(async () => {
    refreshPending = false;
    try {
      await loadSweeps();
      await loadMap();
    } catch (e) {
      $("live").textContent = `refresh failed: ${e.message}`;
    }
  }, 500);
}

// Server-sent events over fetch (EventSource cannot send the Authorization header):
// parse `event:` / `data:` blocks; reconnect after a pause when the stream ends.
async function connect() {
  const on = (type, data) => {
    let d = {};
    try {
      d = JSON.parse(data || "{}");
    } catch (e) {}
    if (type === "lagged" || current === null || !d.sweep_ids || d.sweep_ids.includes(current) || d.sweep_id !== undefined)
      scheduleRefresh();
  };
  for (;;) {
    try {
      const r = await authFetch("/api/v1/events", { headers: { Accept: "text/event-stream" } });
      if (!r.ok || !r.body) throw new Error(`${r.status}`);
      $("live").textContent = "live";
      const reader = r.body.getReader();
      const dec = new TextDecoder();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += dec.decode(value, { stream: true });
        let k;
        while ((k = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, k);
          buf = buf.slice(k + 2);
          let type = "message", data = "";
          for (const line of block.split("\n")) {
            if (line.startsWith("event:")) type = line.slice(6).trim();
            else if (line.startsWith("data:")) data += line.slice(5).trim();
          }
          if (["job", "sweep", "lagged"].includes(type)) on(type, data);
        }
      }
    } catch (e) {}
    $("live").textContent = "reconnecting…";
    await new Promise((res) => setTimeout(res, 2000));
  }
}

// Hover / focus: the cell's numbers.
function cellText(el) {
  const d = el.dataset;
  const f = (x) => (x === "" || x === undefined ? "–" : Number(x).toFixed(3));
  const v = Number(d.v);
  return (
    `φ = ${Number(d.phi).toFixed(3)}\nv = ${v >= 1 ? v.toFixed(2) : v.toPrecision(3)} m/s\n` +
    `γ = ${f(d.gamma)}   γ₂ = ${f(d.gamma2)}\noutcome: ${d.outcome || "–"}\nstate: ${d.state}` +
    (d.counts ? `\n${d.counts}` : "") +
    (Number(d.undecided) > 0 ? `\n${d.undecided} undecided (cut off by the time limit)` : "") +
    (Number(d.inaccurate) > 0 ? `\n${d.inaccurate} inaccurate (energy error over the tolerance)` : "") +
    (d.maxError ? `\nenergy error ≤ ${Number(d.maxError).toExponential(2)}` : "") +
    (d.dt ? `\ndt ${d.dt.split("/").map((x) => Number(x).toExponential(2)).filter((x, i, a) => a.indexOf(x) === i).join("–")} s` : "") +
    (d.moments ? `\n${d.moments}` : "") +
    (d.orientation === "avg" ? "\n(average over orientations)" : `\norientation ${Number(d.orientation) + 1}`)
  );
}

function showTip(el, x, y) {
  const tip = $("tooltip");
  tip.textContent = cellText(el);
  tip.hidden = false;
  tip.style.left = `${x + 14}px`;
  tip.style.top = `${y + 14}px`;
}

const mapEl = $("map");
mapEl.addEventListener("mousemove", (e) => {
  const el = e.target.closest(".cell");
  if (el) showTip(el, e.clientX, e.clientY);
  else $("tooltip").hidden = true;
});
mapEl.addEventListener("mouseleave", () => ($("tooltip").hidden = true));
mapEl.addEventListener("focusin", (e) => {
  const el = e.target.closest(".cell");
  if (!el) return;
  const r = el.getBoundingClientRect();
  showTip(el, r.right, r.top);
});
mapEl.addEventListener("focusout", () => ($("tooltip").hidden = true));
mapEl.addEventListener("click", (e) => {
  const el = e.target.closest(".cell");
  if (el && el.dataset.job) showJob(Number(el.dataset.job));
});
mapEl.addEventListener("keydown", (e) => {
  const el = e.target.closest(".cell");
  if (el && (e.key === "Enter" || e.key === " ") && el.dataset.job) {
    e.preventDefault();
    showJob(Number(el.dataset.job));
  }
});

// The ledger plot: kinetic energy, potentials and each dissipation channel over time.
const SERIES = [
  ["kinetic (trans. + rot.)", (r) => r.e_kin + r.e_rot, "#2b6cb0"],
  ["potentials: normal, roll, slide, twist", (r) => r.u_normal + r.u_roll + r.u_slide + r.u_twist, "#805ad5"],
  ["dissipated: normal damping", (r) => r.diss_damping, "#dd6b20"],
  ["dissipated: contact breaking", (r) => r.diss_contact, "#c53030"],
  ["dissipated: rolling", (r) => r.diss_rolling, "#38a169"],
  ["dissipated: sliding", (r) => r.diss_sliding, "#d69e2e"],
  ["dissipated: twisting", (r) => r.diss_twisting, "#718096"],
  ["total (conserved)", (r) => r.e_total, "#1a202c"],
];

// Ticks at a round step (1, 2 or 5 × 10^k), at most `most` of them in [lo, hi], and
// the decimals their labels need (issue 31: the ledger's ticks were quarters).
function niceTicks(lo, hi, most) {
  if (!(hi > lo)) return { ticks: [lo], decimals: 0 };
  const k = Math.floor(Math.log10((hi - lo) / most));
  const step = [1, 2, 5, 10].map((m) => m * 10 ** k).find((st) => (hi - lo) / st <= most);
  const ticks = [];
  for (let i = Math.ceil(lo / step - 1e-9); i * step <= hi + 1e-9 * step; i++) ticks.push(i * step);
  return { ticks, decimals: Math.max(0, -Math.floor(Math.log10(step) + 1e-9)) };
}

const SUPERSCRIPT = { "-": "⁻", 0: "⁰", 1: "¹", 2: "²", 3: "³", 4: "⁴", 5: "⁵", 6: "⁶", 7: "⁷", 8: "⁸", 9: "⁹" };

function ledgerSvg(rows) {
  const W = 800, H = 320, L = 60, R = 290, T = 12, B = 40;
  if (!rows || rows.length < 2) return "<p>No ledger recorded.</p>";
  const t = rows.map((r) => r.time_s * 1e6);
  const t0 = Math.min(...t), t1 = Math.max(...t);
  // From the lowest series to the highest: the potentials (JKR's normal potential) are
  // negative in contact, and a y axis from 0 clipped them (issue 43), so the terms
  // looked as if they did not add up to the conserved total.
  let ymax = 0, ymin = 0;
  for (const [, f] of SERIES) for (const r of rows) { ymax = Math.max(ymax, f(r)); ymin = Math.min(ymin, f(r)); }
  const pad = 0.05 * (ymax - ymin || 1);
  ymax = ymax > 0 || ymin < 0 ? ymax + pad : 1;
  if (ymin < 0) ymin -= pad;
  // Energies in units of 10^e J, so the ticks are round numbers.
  const e = Math.floor(Math.log10(Math.max(ymax, -ymin)));
  const unit = 10 ** e;
  const px = (x) => L + ((x - t0) / (t1 - t0 || 1)) * (W - L - R);
  const py = (y) => T + (1 - (y - ymin) / (ymax - ymin)) * (H - T - B);
  // As wide as the page allows (the legend was cut off on a narrow page).
  let s = `<svg xmlns="http://www.w3.org/2000/svg" width="${W}" height="${H}" viewBox="0 0 ${W} ${H}" style="max-width:100%;height:auto" role="img" aria-label="energy ledger over time" font-size="12">`;
  s += `<rect x="${L}" y="${T}" width="${W - L - R}" height="${H - T - B}" fill="none" stroke="#333"/>`;
  if (ymin < 0) s += `<line class="zero" x1="${L}" x2="${W - R}" y1="${py(0)}" y2="${py(0)}" stroke="#a0aec0" stroke-dasharray="3 3"/>`;
  // Up to 8, so at least 3 (a round step is at most 2.5 × one that would give more
  // than 8): the axis now spans the negative potentials too, and 5 left two ticks.
  const yt = niceTicks(ymin / unit, ymax / unit, 8);
  for (const y of yt.ticks) {
    s += `<line class="tick" x1="${L - 4}" x2="${L}" y1="${py(y * unit)}" y2="${py(y * unit)}" stroke="#333"/>`;
    s += `<text class="y-tick" x="${L - 6}" y="${py(y * unit) + 4}" text-anchor="end">${y.toFixed(yt.decimals)}</text>`;
  }
  const xt = niceTicks(t0, t1, 6);
  for (const x of xt.ticks) {
    s += `<line class="tick" x1="${px(x)}" x2="${px(x)}" y1="${H - B}" y2="${H - B + 4}" stroke="#333"/>`;
    s += `<text class="x-tick" x="${px(x)}" y="${H - B + 16}" text-anchor="middle">${x.toFixed(xt.decimals)}</text>`;
  }
  const exp = String(e).split("").map((c) => SUPERSCRIPT[c]).join("");
  s += `<text x="${(L + W - R) / 2}" y="${H - 6}" text-anchor="middle">t (µs)</text>`;
  s += `<text transform="translate(14,${(T + H - B) / 2}) rotate(-90)" text-anchor="middle">energy (10${exp} J)</text>`;
  SERIES.forEach(([name, f, colour], k) => {
    const pts = rows.map((r, i) => `${px(t[i]).toFixed(1)},${py(f(r)).toFixed(1)}`).join(" ");
    s += `<polyline class="series" data-series="${name}" fill="none" stroke="${colour}" stroke-width="1.6" points="${pts}"/>`;
    s += `<line x1="${W - R + 12}" x2="${W - R + 32}" y1="${T + 10 + k * 18}" y2="${T + 10 + k * 18}" stroke="${colour}" stroke-width="2"/>`;
    s += `<text class="legend" x="${W - R + 38}" y="${T + 14 + k * 18}">${name}</text>`;
  });
  return s + "</svg>";
}

// The 3D view of a collision's frames (wire::frames): the monomers as shaded spheres,
// drawn far to near on a 2D canvas (orthographic), rotated by dragging, zoomed by the
// wheel, coloured by body of origin or by fragment (largest first). No library.
const ORIGIN_COLOURS = ["#2b6cb0", "#dd6b20"];
const FRAGMENT_COLOURS = ["#4a5568", "#e53e3e", "#38a169", "#d69e2e", "#805ad5", "#319795", "#d53f8c", "#3182ce", "#c05621", "#718096"];
const view = { frames: null, k: 0, rot: [1, 0, 0, 0, 1, 0, 0, 0, 1], zoom: 1, drag: null };

function matMul(a, b) {
  const c = new Array(9).fill(0);
  for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) for (let k = 0; k < 3; k++) c[3 * i + j] += a[3 * i + k] * b[3 * k + j];
  return c;
}
function rotX(t) { const c = Math.cos(t), s = Math.sin(t); return [1, 0, 0, 0, c, -s, 0, s, c]; }
function rotY(t) { const c = Math.cos(t), s = Math.sin(t); return [c, 0, s, 0, 1, 0, -s, 0, c]; }

function hexRgb(h) { return [1, 3, 5].map((k) => parseInt(h.slice(k, k + 2), 16)); }

// Each monomer's colour index: origin (0 projectile, 1 target) or fragment rank by size.
function colourIndex(f) {
  if ($("view3d-colour").value === "origin" && view.frames.projectile_monomers !== undefined) {
    const p = view.frames.projectile_monomers;
    return f.fragment.map((_, k) => (k < p ? 0 : 1));
  }
  const size = new Map();
  for (const id of f.fragment) size.set(id, (size.get(id) || 0) + 1);
  const rank = new Map([...size.entries()].sort((a, b) => b[1] - a[1] || a[0] - b[0]).map(([id], r) => [id, r]));
  return f.fragment.map((id) => Math.min(rank.get(id), FRAGMENT_COLOURS.length - 1));
}

function drawView() {
  const canvas = $("view3d");
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height;
  ctx.fillStyle = "#ffffff";
  ctx.fillRect(0, 0, W, H);
  if (!view.frames) return;
  const f = view.frames.frames[view.k];
  const n = f.positions_um.length;
  // Centre on the frame's centroid. Fit each frame (the default: fragments flying
  // apart stay in view), or the start of the run (frame 0) so frames compare in scale.
  const c = [0, 1, 2].map((a) => f.positions_um.reduce((s, p) => s + p[a], 0) / Math.max(1, n));
  const fit = $("view3d-fit").checked ? f : view.frames.frames[0];
  const cf = [0, 1, 2].map((a) => fit.positions_um.reduce((s, p) => s + p[a], 0) / Math.max(1, n));
  let extent = 0;
  for (const p of fit.positions_um) extent = Math.max(extent, Math.hypot(p[0] - cf[0], p[1] - cf[1], p[2] - cf[2]));
  view.extent = extent;
  const r = view.frames.radius_m * 1e6;
  const scale = (view.zoom * 0.45 * Math.min(W, H)) / (extent + r);
  const R = view.rot;
  const pts = new Array(n);
  let zmin = Infinity, zmax = -Infinity;
  for (let k = 0; k < n; k++) {
    const p = f.positions_um[k];
    const x = p[0] - c[0], y = p[1] - c[1], z = p[2] - c[2];
    const X = R[0] * x + R[1] * y + R[2] * z, Y = R[3] * x + R[4] * y + R[5] * z, Z = R[6] * x + R[7] * y + R[8] * z;
    pts[k] = [X, Y, Z, k];
    zmin = Math.min(zmin, Z);
    zmax = Math.max(zmax, Z);
  }
  pts.sort((a, b) => a[2] - b[2]); // far (small z) first
  const idx = colourIndex(f);
  const palette = ($("view3d-colour").value === "origin" && view.frames.projectile_monomers !== undefined ? ORIGIN_COLOURS : FRAGMENT_COLOURS).map(hexRgb);
  const rp = Math.max(1, r * scale);
  for (const [X, Y, Z, k] of pts) {
    const depth = zmax > zmin ? (Z - zmin) / (zmax - zmin) : 1;
    const light = 0.55 + 0.45 * depth;
    const [cr, cg, cb] = palette[idx[k]];
    const sx = W / 2 + X * scale, sy = H / 2 - Y * scale;
    ctx.beginPath();
    ctx.arc(sx, sy, rp, 0, 2 * Math.PI);
    ctx.fillStyle = `rgb(${Math.round(cr * light)},${Math.round(cg * light)},${Math.round(cb * light)})`;
    ctx.fill();
    if (rp > 3) {
      ctx.lineWidth = 0.6;
      ctx.strokeStyle = "rgba(0,0,0,0.35)";
      ctx.stroke();
      ctx.beginPath();
      ctx.arc(sx - rp * 0.35, sy - rp * 0.35, rp * 0.3, 0, 2 * Math.PI);
      ctx.fillStyle = `rgba(255,255,255,${0.35 * light})`;
      ctx.fill();
    }
  }
  canvas.dataset.drawn = String(n);
  // How many monomers lie outside the canvas (0 when fitted: the browser test checks).
  canvas.dataset.outside = String(pts.filter(([X, Y]) => Math.abs(X * scale) > W / 2 || Math.abs(Y * scale) > H / 2).length);
  canvas.dataset.frame = f.label;
  const frags = new Set(f.fragment).size;
  $("view3d-label").textContent = `${f.label} at t = ${(f.time_s * 1e6).toFixed(3)} µs (step ${f.step}), ${n} monomers, ${frags} fragment${frags === 1 ? "" : "s"}`;
  $("view3d-legend").textContent =
    $("view3d-colour").value === "origin" && view.frames.projectile_monomers !== undefined
      ? "blue: projectile · orange: target"
      : "grey: the largest fragment · then red, green, yellow, … by size";
}

function showFrame(k) {
  view.k = k;
  for (const b of $("view3d-frames").querySelectorAll("button")) b.setAttribute("aria-pressed", String(Number(b.dataset.k) === k));
  drawView();
}

async function loadFrames(id) {
  $("view3d-fig").hidden = true;
  view.frames = null;
  let frames;
  try {
    frames = await getJSON(`/api/v1/jobs/${id}/frames`);
  } catch (e) {
    return; // no frames kept (`frames: 0`) or not a finished collision
  }
  view.frames = frames;
  view.zoom = 1;
  view.rot = matMul(rotX(-0.35), rotY(0.5));
  const box = $("view3d-frames");
  box.replaceChildren();
  frames.frames.forEach((f, k) => {
    const b = document.createElement("button");
    b.type = "button";
    b.dataset.k = k;
    b.textContent = f.label === "t" ? `t = ${(f.time_s * 1e6).toFixed(2)} µs` : f.label;
    b.addEventListener("click", () => showFrame(k));
    box.appendChild(b);
  });
  download($("frames-extxyz"), `/api/v1/jobs/${id}/frames.extxyz`, `job-${id}-frames.extxyz`);
  $("view3d-fig").hidden = false;
  showFrame(frames.frames.length - 1);
}

(function viewControls() {
  const canvas = $("view3d");
  canvas.addEventListener("pointerdown", (e) => {
    view.drag = [e.clientX, e.clientY];
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!view.drag) return;
    const [x0, y0] = view.drag;
    view.drag = [e.clientX, e.clientY];
    view.rot = matMul(matMul(rotY((e.clientX - x0) * 0.01), rotX((e.clientY - y0) * 0.01)), view.rot);
    drawView();
  });
  const end = () => (view.drag = null);
  canvas.addEventListener("pointerup", end);
  canvas.addEventListener("pointercancel", end);
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    view.zoom = Math.min(20, Math.max(0.2, view.zoom * Math.exp(-e.deltaY * 0.001)));
    drawView();
  }, { passive: false });
  $("view3d-colour").addEventListener("change", drawView);
  $("view3d-fit").addEventListener("change", drawView);
})();

async function showJob(id) {
  const job = await getJSON(`/api/v1/jobs/${id}`);
  if (current !== null) setHash(current, id);
  shownJob = id;
  $("job").hidden = false;
  const spec = job.spec || {};
  $("job-title").textContent = `Job ${id} (${job.kind}): ${job.state}`;
  const res = job.result || {};
  const items = [
    ["filling factor", spec.projectile ? spec.projectile.recipe.filling_factor : "–"],
    ["velocity", spec.velocity_m_s !== undefined ? `${spec.velocity_m_s} m/s` : "–"],
    ["orientation", spec.orientation ? `${spec.orientation} (seed ${spec.orientation_seed})` : "–"],
    ["γ", res.gamma !== undefined ? res.gamma.toFixed(4) : "–"],
    ["γ₂", res.gamma2 !== undefined ? res.gamma2.toFixed(4) : "–"],
    ["outcome", res.outcome ? (res.provisional_outcome && res.provisional_outcome !== res.outcome ? `${res.outcome} (provisionally ${res.provisional_outcome})` : res.outcome) : "–"],
    ["stop reason", res.stop_reason || "–"],
    ["steps", res.steps !== undefined ? `${res.steps} (${(res.simulated_time_s * 1e6).toFixed(2)} µs)` : job.progress ? `${job.progress.steps} so far` : "–"],
    ["wall time", res.wall_time_s !== undefined ? `${res.wall_time_s.toFixed(2)} s` : "–"],
    ["monomers", res.monomers !== undefined ? res.monomers : "–"],
    ["ledger error", res.energy_error_rel !== undefined && res.energy_error_rel !== null ? res.energy_error_rel.toExponential(2) + (res.energy_tolerance ? ` (tolerance ${res.energy_tolerance.toExponential(2)})` : "") : "–"],
    ["time step", res.dt_s ? `${res.dt_s.toExponential(2)} s` + (res.rejected_attempts && res.rejected_attempts.length ? ` (after ${res.rejected_attempts.map((a) => `${a.dt_s.toExponential(2)} s: error ${a.energy_error_rel === null ? "not finite" : a.energy_error_rel.toExponential(2)}`).join(", ")})` : "") : "–"],
    ["attempts", `${job.attempts} of ${job.max_attempts}`],
    ["error", job.error || "–"],
  ];
  const dl = $("job-summary");
  dl.replaceChildren();
  for (const [k, v] of items) {
    const dt = document.createElement("dt");
    dt.textContent = k;
    const dd = document.createElement("dd");
    dd.textContent = v;
    dl.append(dt, dd);
  }
  $("ledger-plot").innerHTML = "<p>Loading the ledger…</p>";
  $("ledger-csv").hidden = true;
  if (job.kind === "collision" && job.state === "succeeded") {
    // At most 2000 points for the plot; the whole ledger is one click away as CSV.
    getJSON(`/api/v1/jobs/${id}/ledger?points=2000`)
      .then((l) => {
        $("ledger-plot").innerHTML = ledgerSvg(l.points);
        $("ledger-rows").textContent =
          l.points.length < l.rows ? `${l.points.length} of ${l.rows} rows shown` : `${l.rows} rows`;
        download($("ledger-csv-link"), `/api/v1/jobs/${id}/ledger.csv`, `job-${id}-ledger.csv`);
        $("ledger-csv").hidden = false;
      })
      .catch((e) => ($("ledger-plot").innerHTML = `<p>No ledger (${e.message}).</p>`));
  } else $("ledger-plot").innerHTML = "<p>No ledger recorded.</p>";
  if (job.kind === "collision" && job.state === "succeeded" && res.frames_artifact) loadFrames(id);
  else $("view3d-fig").hidden = true;
  const tb = $("attempts").querySelector("tbody");
  tb.replaceChildren();
  for (const a of job.attempt_history || []) {
    const tr = document.createElement("tr");
    for (const v of [a.number, a.worker, a.outcome || "running", a.resumed_from_step ?? "–", a.error || ""]) {
      const td = document.createElement("td");
      td.textContent = v;
      tr.appendChild(td);
    }
    tb.appendChild(tr);
  }
  $("provenance").textContent = JSON.stringify(res.provenance || spec, null, 2);
  $("job-title").focus();
}

$("phi-axis").addEventListener("change", () => loadMap());
$("size-pair").addEventListener("change", () => loadMap());
$("map-rule").addEventListener("change", () => loadMap());
for (const id of ["map-layout", "map-colour", "map-units"]) $(id).addEventListener("change", () => loadMap());

// A link or a typed address to another sweep or cell (`#sweep=ID&job=JOB`) shows it.
window.addEventListener("hashchange", async () => {
  const { sweep, job } = hashIds();
  if (sweep !== null && sweep !== current) await selectSweep(sweep);
  if (job !== null && job !== shownJob) await showJob(job);
});

(async function main() {
  try {
    await loadSweeps();
    const { sweep, job } = hashIds();
    if (sweep !== null) await selectSweep(sweep);
    if (job !== null) await showJob(job);
    connect();
  } catch (e) {
    $("live").textContent = `cannot reach the coordinator: ${e.message}`;
  }
})();
