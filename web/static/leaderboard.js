// Leaderboard page: the ranked rows of the leaderboard JSON (its columns from the KPI registry) in a DataTable.
import DataTable from "/vendor/datatables.mjs";
import { escapeHTML, fmt, getJSON, paramsText, signed } from "/static/api.js";

const table = document.getElementById("leaderboard");
const select = document.getElementById("distribution");
let dataTable = null;

const FLAG_COLOURS = ["red", "black"];

// One cell of a registry column: numbers scaled, rounded and signed as the column says; a column
// marked by a flag shows the flag's triangle when the flag is set.
function cell(column, row, flag) {
  const value = row[column.name];
  if (column.type === "string") {
    const text = column.name === "submitted_at" ? (value || "").slice(0, 10) : value || "";
    return escapeHTML(text);
  }
  if (column.type === "bool") return value ? "yes" : "";
  const scaled = value === null || value === undefined ? null : value * column.scale;
  const text = column.signed ? signed(scaled, column.decimals) : fmt(scaled, column.decimals);
  if (flag && row[flag.name]) {
    return `<span class="flag flag-${flag.colour}" title="${escapeHTML(flag.header)}: dropped by more than ` +
      `${dropThreshold} %">▼ ${text}</span>`;
  }
  return text;
}

let dropThreshold = 10;

function controllerCell(r) {
  return `<a class="run-link" href="/runs/${encodeURIComponent(r.run_id)}">${escapeHTML(r.controller)}</a>` +
    `<div class="muted">${escapeHTML(paramsText(r.params))}</div>` +
    (r.is_baseline ? ' <span class="badge">baseline</span>' : "") +
    (r.stale ? ' <span class="stale-mark" title="older model version">stale</span>' : "");
}

function render(board) {
  dropThreshold = board.drop_threshold_pct;
  document.querySelectorAll(".drop-threshold").forEach((el) => { el.textContent = fmt(dropThreshold, 0); });
  const flags = {};
  board.columns.filter((c) => c.role === "flag").forEach((c, i) => {
    flags[c.flags] = { ...c, colour: FLAG_COLOURS[i % FLAG_COLOURS.length] };
  });
  const shown = board.columns.filter((c) => c.role !== "flag");
  const rank = board.columns.find((c) => c.role === "rank");
  const base = board.baseline;
  document.getElementById("baseline-line").textContent = base
    ? `Baseline: ${base.controller} (${base.run_id}), ${fmt(base[rank.name])} ${rank.unit}`
    : "No baseline run for this scenario yet: improvements cannot be computed.";
  const columns = [{ title: "Rank", className: "dt-right" }, { title: "Controller" },
    ...shown.map((c) => ({ title: c.header, className: c.type === "string" ? "" : "dt-right" })),
    { title: "Compare", orderable: false, searchable: false }];
  const rows = board.rows.map((r) => [
    r.rank,
    controllerCell(r),
    ...shown.map((c) => cell(c, r, flags[c.name])),
    `<input type="checkbox" class="compare-pick" value="${escapeHTML(r.run_id)}" aria-label="compare">`,
  ]);
  if (dataTable) {
    dataTable.destroy();
    table.replaceChildren(); // the next table builds its own header from the columns
  }
  dataTable = new DataTable(table, { data: rows, columns, order: [[0, "asc"]], pageLength: 25 });
  table.dataset.loaded = String(rows.length);
}

async function load() {
  const url = `${table.dataset.api}?distribution=${encodeURIComponent(select.value)}`;
  render(await getJSON(url));
}

document.getElementById("compare-button").addEventListener("click", () => {
  const picked = [...document.querySelectorAll(".compare-pick:checked")].map((box) => box.value);
  if (picked.length < 2) {
    document.getElementById("compare-hint").textContent = "pick two or more runs to compare";
    return;
  }
  window.location.href = `/compare?runs=${picked.map(encodeURIComponent).join(",")}`;
});

select.addEventListener("change", () => {
  const params = new URLSearchParams(window.location.search);
  params.set("distribution", select.value);
  window.history.replaceState(null, "", `?${params}`);
  load();
});
load().catch((error) => {
  table.insertAdjacentHTML("beforebegin", `<p class="error">${escapeHTML(error.message)}</p>`);
});
