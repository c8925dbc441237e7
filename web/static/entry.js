// Entry page: the entry's intervals and its runs (seeds) from {API}/entries/{id}.
import { escapeHTML, fmt, getJSON, intervalHTML, reproductionText } from "/static/api.js";

const root = document.getElementById("entry");

function rankLine(data) {
  const e = data.ranked;
  if (!e) return "not ranked yet: none of its runs is done with the current energy model and query version";
  return `rank ${e.band_label} of ${data.n_entries} · ${e.n} seed${e.n === 1 ? "" : "s"} · ` +
    `reproduction: ${reproductionText(e.reproduction)}`;
}

function intervalRows(data) {
  const e = data.ranked;
  if (!e) return "";
  const rows = data.columns.filter((c) => c.role !== "flag").map((c) =>
    `<tr data-column="${escapeHTML(c.name)}"><th>${escapeHTML(c.header)}</th><td>${intervalHTML(e[c.name], c)}</td></tr>`);
  data.columns.filter((c) => c.role === "flag").forEach((c) => {
    const set = e[c.name];
    const text = set === null || set === undefined ? "–" : set ? "yes" : "no";
    rows.push(`<tr data-column="${escapeHTML(c.name)}"><th>${escapeHTML(c.label)}</th><td>${text}` +
      `${e[`${c.name}_uncertain`] ? ' <span class="uncertain">uncertain</span>' : ""}</td></tr>`);
  });
  return rows.join("");
}

// Mean fleet mpg under each energy-model family's fleet mix (the JSON's by_family), with its interval.
function familyRows(data) {
  const mpg = data.columns.find((c) => c.role === "rank");
  return data.by_family.map((f) => `<tr data-family="${escapeHTML(f.family_id)}">` +
    `<th title="${escapeHTML(f.family_title)}">${escapeHTML(f.family_id)}</th>` +
    `<td>${escapeHTML(f.distribution_id)}</td><td class="num">${intervalHTML(f.fuel_economy_mpg, mpg)}</td></tr>`).join("");
}

// One row per run: id, seed, status, each of the JSON's run_columns (registry columns), reproduction.
function runHead(data) {
  return "<tr><th>Run</th><th>Seed</th><th>Status</th>" +
    data.run_columns.map((c) => `<th class="num">${escapeHTML(c.header)}</th>`).join("") + "<th>Reproduction</th></tr>";
}

function runRows(data) {
  return data.runs.map((r) => `<tr data-run="${escapeHTML(r.run_id)}">` +
    `<td><a href="/runs/${encodeURIComponent(r.run_id)}">${escapeHTML(r.run_id)}</a>` +
    `${r.is_baseline ? ' <span class="badge">baseline</span>' : ""}</td>` +
    `<td class="num">${escapeHTML(r.seed ?? "–")}</td>` +
    `<td>${escapeHTML(r.status)}${r.stale ? ' <span class="stale-mark">awaiting re-processing</span>' : ""}</td>` +
    data.run_columns.map((c) => {
      const value = r.kpis[c.name];
      return `<td class="num">${escapeHTML(value === null || value === undefined ? "–" : fmt(value * c.scale, c.decimals))}</td>`;
    }).join("") +
    `<td class="reproduction">${escapeHTML(r.reproduction_message)}</td></tr>`).join("");
}

async function load() {
  const data = await getJSON(root.dataset.api);
  document.getElementById("entry-rank").textContent = rankLine(data);
  document.querySelector("#entry-intervals tbody").innerHTML = intervalRows(data);
  document.querySelector("#entry-families thead").innerHTML =
    "<tr><th>Family</th><th>Distribution</th><th class=\"num\">Mean fleet mpg</th></tr>";
  document.querySelector("#entry-families tbody").innerHTML = familyRows(data);
  document.querySelector("#entry-runs thead").innerHTML = runHead(data);
  document.querySelector("#entry-runs tbody").innerHTML = runRows(data);
  root.dataset.loaded = String(data.runs.length);
}

load().catch((error) => {
  document.getElementById("entry-rank").innerHTML = `<span class="error">${escapeHTML(error.message)}</span>`;
});
