// Run page: status, reproduction and KPIs from {API}/runs/{id}, plots from {API}/runs/{id}/plots/*,
// beside the baseline's; links to the run's entry.
import { API, escapeHTML, fmt, getJSON, paramsText, problemList, signed } from "/static/api.js";
import { drawFlow, drawHistograms, drawProfiles, drawRegions, drawTimespace } from "/static/plots.js";

const root = document.getElementById("run");
const runId = root.dataset.run;
const api = root.dataset.api;
const statusBox = document.getElementById("run-status");
const laneSelect = document.getElementById("lane");
const POLL_MS = 1000;
const POLL_LIMIT = 600;

const percent = (share) => (share === null || share === undefined ? "–" : fmt(100 * share, 1));

// The re-simulation check: "reproduced", "not reproduced (fleet mpg 19.42 submitted, 21.03 re-simulated)", ...
function showReproduction(run) {
  const box = document.getElementById("run-reproduction");
  const r = run.reproduction;
  box.dataset.state = r ? r.state : "none";
  box.innerHTML = `Reproduction: <span class="reproduction">${escapeHTML(r ? r.message : "not checked: no re-simulation recorded")}</span>` +
    ` · <a class="entry-link" href="/entries/${encodeURIComponent(run.entry_id)}">entry ${escapeHTML(run.entry_id)}</a>`;
}

function kpiRows(run) {
  const m = run.metadata;
  const rows = [
    ["Scenario", `<a href="/leaderboard/${encodeURIComponent(m.scenario_id)}">${escapeHTML(m.scenario_id)}</a>`],
    ["Controller", `${escapeHTML(m.controller)} <span class="muted">${escapeHTML(paramsText(m.params))}</span>`],
    ["Entry", `<a class="entry-link" href="/entries/${encodeURIComponent(run.entry_id)}">${escapeHTML(run.entry_id)}</a>`],
    ["Seed", escapeHTML(m.seed ?? "–")],
    ["Penetration requested / measured", `${percent(m.penetration)} / ${percent(run.measured_penetration)} %`],
    ["Submitter", escapeHTML(m.submitter)],
    ["Engine", escapeHTML(`${m.engine || ""} ${m.engine_version || ""}`)],
  ];
  if (run.baseline_run_id && run.baseline_run_id !== run.run_id) {
    rows.push(["Baseline", `<a href="/runs/${encodeURIComponent(run.baseline_run_id)}">${escapeHTML(run.baseline_run_id)}</a>`]);
  }
  for (const k of run.kpis.filter((x) => !x.group)) {
    rows.push([escapeHTML(`${k.label}${k.unit ? ` [${k.unit}]` : ""}`), escapeHTML(Number.isInteger(k.value) ? String(k.value) : fmt(k.value, 3))]);
  }
  return rows.map(([k, v]) => `<tr><th>${k}</th><td>${v}</td></tr>`).join("");
}

// Figures that depend on the vehicle distribution: one row per distribution, one column per figure.
function distributionTable(run) {
  const grouped = run.kpis.filter((k) => k.group);
  const groups = [...new Map(grouped.map((k) => [k.group, k])).values()];
  const dists = [...new Set(grouped.map((k) => k.distribution_id))];
  const head = "<tr><th>Distribution</th>" + groups.map((g) =>
    `<th>${escapeHTML(g.label.replace(` (${g.distribution_id})`, ""))}${g.unit ? ` [${escapeHTML(g.unit)}]` : ""}</th>`).join("") + "</tr>";
  const body = dists.map((d) => `<tr><th>${escapeHTML(d)}</th>` + groups.map((g) => {
    const k = grouped.find((x) => x.group === g.group && x.distribution_id === d);
    return `<td class="num">${escapeHTML(fmt(k ? k.value : null, 2))}</td>`;
  }).join("") + "</tr>").join("");
  return `<thead>${head}</thead><tbody>${body}</tbody>`;
}

// Fleet mpg under each energy-model family's fleet mix, beside the scenario baseline's (the JSON's by_family).
function familyTable(run) {
  const hasBaseline = Boolean(run.baseline_run_id);
  const head = "<tr><th>Family</th><th>Distribution</th><th class=\"num\">Fleet mpg</th>" +
    (hasBaseline ? "<th class=\"num\">Baseline mpg</th><th class=\"num\">mpg change [%]</th>" : "") + "</tr>";
  const body = run.by_family.map((f) => `<tr data-family="${escapeHTML(f.family_id)}">` +
    `<th title="${escapeHTML(f.family_title)}">${escapeHTML(f.family_id)}</th>` +
    `<td>${escapeHTML(f.distribution_id)}</td>` +
    `<td class="num mpg">${escapeHTML(fmt(f.fuel_economy_mpg, 2))}</td>` +
    (hasBaseline ? `<td class="num baseline-mpg">${escapeHTML(fmt(f.baseline_mpg, 2))}</td>` +
      `<td class="num change">${escapeHTML(signed(f.mpg_change_pct, 2))}</td>` : "") + "</tr>").join("");
  return `<thead>${head}</thead><tbody>${body}</tbody>`;
}

async function drawLane(lane, baselineId) {
  const [run, base] = await Promise.all([
    getJSON(`${api}/plots/timespace?lane=${lane}`),
    optional(baselineId && `${API}/runs/${encodeURIComponent(baselineId)}/plots/timespace?lane=${lane}`),
  ]);
  // One colour scale for both diagrams, so equal colours mean equal speeds side by side.
  const top = Math.max(run.speed_max, base ? base.speed_max : 0);
  await drawTimespace("timespace", { ...run, speed_max: top }, `lane ${lane}`);
  if (base) await drawTimespace("timespace-baseline", { ...base, speed_max: top }, `baseline, lane ${lane}`);
}

async function optional(url) {
  return url ? getJSON(url) : null;
}

async function drawAll(run) {
  const baselineId = run.baseline_run_id && run.baseline_run_id !== run.run_id ? run.baseline_run_id : null;
  const baseApi = baselineId ? `${API}/runs/${encodeURIComponent(baselineId)}` : null;
  laneSelect.innerHTML = run.lanes.map((l) => `<option value="${l}">${l}</option>`).join("");
  laneSelect.addEventListener("change", () => drawLane(laneSelect.value, baselineId));
  if (!baselineId) document.getElementById("timespace-baseline").textContent = "no baseline to show";
  await drawLane(run.lanes[0] ?? 0, baselineId);
  const [hist, tele, baseTele, flow, baseFlow, regions, baseRegions] = await Promise.all([
    getJSON(`${api}/plots/histograms`),
    getJSON(`${api}/plots/telemetry`),
    optional(baseApi && `${baseApi}/plots/telemetry`),
    getJSON(`${api}/plots/flow`),
    optional(baseApi && `${baseApi}/plots/flow`),
    getJSON(`${api}/plots/regions`),
    optional(baseApi && `${baseApi}/plots/regions`),
  ]);
  await drawHistograms("histograms", hist);
  await drawProfiles("by-time", tele.by_time, baseTele && baseTele.by_time);
  await drawProfiles("by-distance", tele.by_distance, baseTele && baseTele.by_distance);
  await drawFlow("flow", flow, baseFlow);
  await drawRegions("regions", regions, baseRegions);
  root.dataset.drawn = "true";
}

async function follow() {
  for (let i = 0; i < POLL_LIMIT; i += 1) {
    const run = await getJSON(api);
    statusBox.textContent = `status: ${run.status}${run.stale ? " (stale: older model version)" : ""}`;
    statusBox.dataset.status = run.status;
    showReproduction(run);
    if (run.status === "done") {
      document.querySelector("#kpis tbody").innerHTML = kpiRows(run);
      document.getElementById("by-distribution").innerHTML = distributionTable(run);
      document.getElementById("by-family").innerHTML = familyTable(run);
      return drawAll(run);
    }
    if (run.status === "rejected" || run.status === "failed") {
      statusBox.append(problemList(run.reasons)); // each with its file, row and column
      return null;
    }
    await new Promise((resolve) => { setTimeout(resolve, POLL_MS); });
  }
  statusBox.textContent += " (stopped following; reload to check again)";
  return null;
}

follow().catch((error) => {
  const text = document.createElement("span");
  text.className = "error";
  text.textContent = error.message;
  statusBox.replaceChildren(text);
});
