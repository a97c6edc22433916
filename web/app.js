// bouncemap page: sweeps with progress, the live map of one sweep (the coordinator's
// own SVG rendering, the same as the downloads and `bouncemap plot`), hover and click
// for a cell, the job's energy ledger. No framework, nothing from the network but the
// coordinator.
"use strict";

const params = new URLSearchParams(location.search);
if (params.get("token")) localStorage.setItem("bouncemap-token", params.get("token"));
const token = localStorage.getItem("bouncemap-token");

function url(path, extra) {
  const q = new URLSearchParams(extra || {});
  if (token) q.set("access_token", token);
  const s = q.toString();
  return s ? `${path}${path.includes("?") ? "&" : "?"}${s}` : path;
}

async function getJSON(path) {
  const r = await fetch(url(path));
  if (!r.ok) throw new Error(`${path}: ${r.status}`);
  return r.json();
}

const $ = (id) => document.getElementById(id);
let current = null; // selected sweep id
let refreshPending = false;

function fmtEta(s) {
  if (s === null || s === undefined) return "–";
  if (s < 90) return `${Math.round(s)} s`;
  if (s < 5400) return `${Math.round(s / 60)} min`;
  return `${(s / 3600).toFixed(1)} h`;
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
        const p = document.createElement("progress");
        p.max = Math.max(1, s.collisions_total);
        p.value = s.collisions_done;
        p.setAttribute("aria-label", `${s.collisions_done} of ${s.collisions_total} collisions`);
        td.append(p, ` ${s.collisions_done}/${s.collisions_total}`);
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
  const [svg, status] = await Promise.all([
    fetch(url(`/api/v1/sweeps/${id}/map.svg`, { interactive: 1 })).then((r) => r.text()),
    getJSON(`/api/v1/sweeps/${id}`),
  ]);
  if (id !== current) return;
  $("map").innerHTML = svg;
  const c = status.counts;
  $("sweep-status").textContent =
    `${status.collisions_done} of ${status.collisions_total} collisions done; ` +
    `${c.leased} running, ${c.queued} queued, ${c.waiting} waiting, ${c.failed} failed, ${c.dead} dead` +
    (status.finished ? "." : `; ETA ${fmtEta(status.eta_s)}.`);
}

async function selectSweep(id) {
  current = id;
  history.replaceState(null, "", `#sweep=${id}`);
  $("sweep").hidden = false;
  const sweeps = await loadSweeps();
  const s = sweeps.find((x) => x.id === id);
  $("sweep-title").textContent = s ? `Sweep ${id}: ${s.name}` : `Sweep ${id}`;
  $("dl-svg").href = url(`/api/v1/sweeps/${id}/map.svg`);
  $("dl-svg").download = `sweep-${id}-map.svg`;
  $("dl-png").href = url(`/api/v1/sweeps/${id}/map.png`);
  $("dl-png").download = `sweep-${id}-map.png`;
  $("dl-csv").href = url(`/api/v1/sweeps/${id}/results.csv`);
  $("dl-csv").download = `sweep-${id}-results.csv`;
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

function connect() {
  const es = new EventSource(url("/api/v1/events"));
  es.onopen = () => ($("live").textContent = "live");
  es.onerror = () => ($("live").textContent = "reconnecting…");
  const on = (e) => {
    const d = JSON.parse(e.data || "{}");
    if (e.type === "lagged" || current === null || !d.sweep_ids || d.sweep_ids.includes(current) || d.sweep_id !== undefined)
      scheduleRefresh();
  };
  for (const t of ["job", "sweep", "lagged"]) es.addEventListener(t, on);
}

// Hover / focus: the cell's numbers.
function cellText(el) {
  const d = el.dataset;
  const f = (x) => (x === "" || x === undefined ? "–" : Number(x).toFixed(3));
  const v = Number(d.v);
  return (
    `φ = ${Number(d.phi).toFixed(3)}\nv = ${v >= 1 ? v.toFixed(2) : v.toPrecision(3)} m/s\n` +
    `γ = ${f(d.gamma)}   γ₂ = ${f(d.gamma2)}\noutcome: ${d.outcome || "–"}\nstate: ${d.state}` +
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
  ["potentials (normal, rolling, sliding, twisting)", (r) => r.u_normal + r.u_roll + r.u_slide + r.u_twist, "#805ad5"],
  ["dissipated: normal damping", (r) => r.diss_damping, "#dd6b20"],
  ["dissipated: contact breaking", (r) => r.diss_contact, "#c53030"],
  ["dissipated: rolling", (r) => r.diss_rolling, "#38a169"],
  ["dissipated: sliding", (r) => r.diss_sliding, "#d69e2e"],
  ["dissipated: twisting", (r) => r.diss_twisting, "#718096"],
  ["total (conserved)", (r) => r.e_total, "#1a202c"],
];

function ledgerSvg(rows) {
  const W = 760, H = 320, L = 70, R = 250, T = 12, B = 40;
  if (!rows || rows.length < 2) return "<p>No ledger recorded.</p>";
  const t = rows.map((r) => r.time_s * 1e6);
  const t0 = Math.min(...t), t1 = Math.max(...t);
  let ymax = 0;
  for (const [, f] of SERIES) for (const r of rows) ymax = Math.max(ymax, f(r));
  ymax = ymax > 0 ? ymax * 1.05 : 1;
  const px = (x) => L + ((x - t0) / (t1 - t0 || 1)) * (W - L - R);
  const py = (y) => T + (1 - y / ymax) * (H - T - B);
  let s = `<svg xmlns="http://www.w3.org/2000/svg" width="${W}" height="${H}" viewBox="0 0 ${W} ${H}" role="img" aria-label="energy ledger over time" font-size="12">`;
  s += `<rect x="${L}" y="${T}" width="${W - L - R}" height="${H - T - B}" fill="none" stroke="#333"/>`;
  for (let k = 0; k <= 4; k++) {
    const y = (ymax * k) / 4;
    s += `<text x="${L - 6}" y="${py(y) + 4}" text-anchor="end">${y.toExponential(1)}</text>`;
    const x = t0 + ((t1 - t0) * k) / 4;
    s += `<text x="${px(x)}" y="${H - B + 16}" text-anchor="middle">${x.toFixed(2)}</text>`;
  }
  s += `<text x="${(L + W - R) / 2}" y="${H - 6}" text-anchor="middle">t (µs)</text>`;
  s += `<text transform="translate(14,${(T + H - B) / 2}) rotate(-90)" text-anchor="middle">energy (J)</text>`;
  SERIES.forEach(([name, f, colour], k) => {
    const pts = rows.map((r, i) => `${px(t[i]).toFixed(1)},${py(f(r)).toFixed(1)}`).join(" ");
    s += `<polyline class="series" data-series="${name}" fill="none" stroke="${colour}" stroke-width="1.6" points="${pts}"/>`;
    s += `<line x1="${W - R + 12}" x2="${W - R + 32}" y1="${T + 10 + k * 18}" y2="${T + 10 + k * 18}" stroke="${colour}" stroke-width="2"/>`;
    s += `<text x="${W - R + 38}" y="${T + 14 + k * 18}">${name}</text>`;
  });
  return s + "</svg>";
}

async function showJob(id) {
  const job = await getJSON(`/api/v1/jobs/${id}`);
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
    ["outcome", res.outcome || "–"],
    ["stop reason", res.stop_reason || "–"],
    ["steps", res.steps !== undefined ? `${res.steps} (${(res.simulated_time_s * 1e6).toFixed(2)} µs)` : job.progress ? `${job.progress.steps} so far` : "–"],
    ["wall time", res.wall_time_s !== undefined ? `${res.wall_time_s.toFixed(2)} s` : "–"],
    ["monomers", res.monomers !== undefined ? res.monomers : "–"],
    ["ledger error", res.energy_error_rel !== undefined ? res.energy_error_rel.toExponential(2) : "–"],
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
  $("ledger-plot").innerHTML = ledgerSvg(res.ledger);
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

(async function main() {
  try {
    await loadSweeps();
    const m = location.hash.match(/sweep=(\d+)/);
    if (m) await selectSweep(Number(m[1]));
    connect();
  } catch (e) {
    $("live").textContent = `cannot reach the coordinator: ${e.message}`;
  }
})();
