// Run page: status, reproduction and KPIs from {API}/runs/{id}, plots from {API}/runs/{id}/plots/*,
// beside the baseline's; links to the run's entry.
import { API, fmt, getJSON, paramsText, problemList, signed } from "/static/api.js";
import { drawFlow, drawHistograms, drawProfiles, drawRegions, drawTimespace } from "/static/plots.js";

const root = document.getElementById("run");
const runId = root.dataset.run;
const api = root.dataset.api;
const statusBox = document.getElementById("run-status");
const laneSelect = document.getElementById("lane");
const POLL_MS = 1000;
const POLL_LIMIT = 600;

const percent = (share) => (share === null || share === undefined ? "–" : fmt(100 * share, 1));

// An element with a class (or none) and children: strings become text nodes, never parsed as HTML.
function el(tag, className, ...children) {
  const node = document.createElement(tag);
  if (className) node.className = className;
  node.append(...children.map((c) => (c instanceof Node ? c : String(c ?? ""))));
  return node;
}

function link(href, className, text) {
  const a = el("a", className, text);
  a.href = href;
  return a;
}

// The re-simulation check: "reproduced", "not reproduced (fleet mpg 19.42 submitted, 21.03 re-simulated)", ...
function showReproduction(run) {
  const box = document.getElementById("run-reproduction");
  const r = run.reproduction;
  box.dataset.state = r ? r.state : "none";
  box.replaceChildren("Reproduction: ",
    el("span", "reproduction", r ? r.message : "not checked: no re-simulation recorded"),
    " · ", link(`/entries/${encodeURIComponent(run.entry_id)}`, "entry-link", `entry ${run.entry_id}`));
}

// The rows of the KPI table: [label, value], the value a string or a node.
function kpiRows(run) {
  const m = run.metadata;
  const controller = document.createDocumentFragment();
  controller.append(String(m.controller ?? ""), " ", el("span", "muted", paramsText(m.params)));
  const rows = [
    ["Scenario", link(`/leaderboard/${encodeURIComponent(m.scenario_id)}`, null, m.scenario_id)],
    ["Controller", controller],
    ["Entry", link(`/entries/${encodeURIComponent(run.entry_id)}`, "entry-link", run.entry_id)],
    ["Seed", m.seed ?? "–"],
    ["Penetration requested / measured", `${percent(m.penetration)} / ${percent(run.measured_penetration)} %`],
    ["Submitter", m.submitter],
    ["Engine", `${m.engine || ""} ${m.engine_version || ""}`],
  ];
  if (run.baseline_run_id && run.baseline_run_id !== run.run_id) {
    rows.push(["Baseline", link(`/runs/${encodeURIComponent(run.baseline_run_id)}`, null, run.baseline_run_id)]);
  }
  for (const k of run.kpis.filter((x) => !x.group)) {
    rows.push([`${k.label}${k.unit ? ` [${k.unit}]` : ""}`, Number.isInteger(k.value) ? String(k.value) : fmt(k.value, 3)]);
  }
  return rows.map(([k, v]) => el("tr", null, el("th", null, k), el("td", null, v)));
}

// Figures that depend on the vehicle distribution: one row per distribution, one column per figure.
function distributionTable(run) {
  const grouped = run.kpis.filter((k) => k.group);
  const groups = [...new Map(grouped.map((k) => [k.group, k])).values()];
  const dists = [...new Set(grouped.map((k) => k.distribution_id))];
  const head = el("tr", null, el("th", null, "Distribution"), ...groups.map((g) =>
    el("th", null, `${g.label.replace(` (${g.distribution_id})`, "")}${g.unit ? ` [${g.unit}]` : ""}`)));
  const body = dists.map((d) => el("tr", null, el("th", null, d), ...groups.map((g) => {
    const k = grouped.find((x) => x.group === g.group && x.distribution_id === d);
    return el("td", "num", fmt(k ? k.value : null, 2));
  })));
  return [el("thead", null, head), el("tbody", null, ...body)];
}

// Fleet mpg under each energy-model family's fleet mix, beside the scenario baseline's (the JSON's by_family).
function familyTable(run) {
  const hasBaseline = Boolean(run.baseline_run_id);
  const head = el("tr", null, el("th", null, "Family"), el("th", null, "Distribution"), el("th", "num", "Fleet mpg"),
    ...(hasBaseline ? [el("th", "num", "Baseline mpg"), el("th", "num", "mpg change [%]")] : []));
  const body = run.by_family.map((f) => {
    const family = el("th", null, f.family_id);
    family.title = f.family_title ?? "";
    const row = el("tr", null, family, el("td", null, f.distribution_id), el("td", "num mpg", fmt(f.fuel_economy_mpg, 2)),
      ...(hasBaseline ? [el("td", "num baseline-mpg", fmt(f.baseline_mpg, 2)),
        el("td", "num change", signed(f.mpg_change_pct, 2))] : []));
    row.dataset.family = f.family_id;
    return row;
  });
  return [el("thead", null, head), el("tbody", null, ...body)];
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
  laneSelect.replaceChildren(...run.lanes.map((l) => {
    const option = el("option", null, l);
    option.value = String(l);
    return option;
  }));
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
      document.querySelector("#kpis tbody").replaceChildren(...kpiRows(run));
      document.getElementById("by-distribution").replaceChildren(...distributionTable(run));
      document.getElementById("by-family").replaceChildren(...familyTable(run));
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
