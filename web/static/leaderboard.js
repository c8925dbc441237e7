// Leaderboard page: one row per entry of the leaderboard JSON (interval columns from the KPI
// registry's descriptions in its "columns"), in a DataTable; below, the agreement of the ranking
// across energy models (the JSON's "agreement") and the runs awaiting re-processing.
import DataTable from "/vendor/datatables.mjs";
import { escapeHTML, fmt, getJSON, intervalHTML, intervalParts, paramsText, reproductionText } from "/static/api.js";

const table = document.getElementById("leaderboard");
const select = document.getElementById("distribution");
let dataTable = null;

// Each flag has its own colour and its own shape (filled: set; hollow: uncertain) and always its
// words, so it is told apart without colour vision too.
const FLAG_STYLES = [{ colour: "red", set: "▼", uncertain: "▽" }, { colour: "black", set: "◆", uncertain: "◇" }];

// Cells are {display, sort}: DataTables shows one and orders by the other.
const cell = (display, sort) => ({ display, sort: sort ?? display });
const pick = (data, type) => (type === "display" || type === "filter" ? data.display : data.sort);

function entryLink(e, text) {
  return `<a class="entry-link" href="/entries/${encodeURIComponent(e.entry_id)}">${text}</a>`;
}

function shownParams(e) {
  // The parameters set away from the controller's defaults; the entry page lists them all.
  if (paramsText(e.params_changed)) return paramsText(e.params_changed);
  return Object.keys(e.params || {}).length ? "default parameters" : "";
}

// Names the entry the checkbox picks, so a screen reader tells each apart: "Compare idm default parameters, entry e51c…".
function compareLabel(e) {
  return `Compare ${[e.controller, shownParams(e)].filter(Boolean).join(" ")}, entry ${e.entry_id}`;
}

function controllerCell(e) {
  return entryLink(e, escapeHTML(e.controller)) +
    `<div class="muted" title="${escapeHTML(paramsText(e.params))}">${escapeHTML(shownParams(e))}</div>` +
    (e.is_baseline ? ' <span class="badge">baseline</span>' : "");
}

function penetrationCell(e, measuredColumn) {
  const requested = e.penetration === null || e.penetration === undefined ? "–" : fmt(100 * e.penetration, 1);
  const measured = measuredColumn ? intervalParts(e.measured_penetration, measuredColumn).value : "–";
  return `<span title="requested / measured">${escapeHTML(requested)} / ${escapeHTML(measured)}</span>`;
}

function flagsCell(e, flags, threshold) {
  return flags.map((f) => {
    const set = e[f.name];
    const uncertain = e[`${f.name}_uncertain`];
    if (!set && !uncertain) return "";
    const words = `${f.label.toLowerCase()}${uncertain ? " (uncertain)" : ""}`;
    const title = `${f.label}: the mean change is ${set ? "below" : "above"} −${threshold} %` +
      (uncertain ? `, but its interval crosses −${threshold} %` : "");
    return `<span class="flag flag-${f.colour}${uncertain ? " uncertain" : ""}" data-flag="${escapeHTML(f.name)}" ` +
      `title="${escapeHTML(title)}"><span aria-hidden="true">${set ? f.set : f.uncertain}</span> ${escapeHTML(words)}</span>`;
  }).filter(Boolean).join("<br>");
}

// The legend's flags, from the same styles as the table's: "▼ inflow drop · ◆ speed drop".
function flagLegend(flags) {
  const box = document.getElementById("flag-legend");
  box.replaceChildren();
  flags.forEach((f, i) => {
    const mark = document.createElement("span");
    mark.className = `flag flag-${f.colour}`;
    mark.dataset.flag = f.name;
    mark.textContent = `${f.set} ${f.label.toLowerCase()}`;
    box.append(...(i ? [" · ", mark] : [mark]));
  });
}

function baselineLine(board, rank) {
  const base = board.entries.find((e) => e.entry_id === board.baseline_entry_id);
  const line = document.getElementById("baseline-line");
  if (!base) {
    line.textContent = "No baseline run for this scenario yet: changes cannot be computed.";
    return;
  }
  line.innerHTML = `Baseline entry: ${entryLink(base, escapeHTML(base.controller))} (${base.n} ` +
    `seed${base.n === 1 ? "" : "s"}), ${intervalHTML(base[rank.name], rank)} ${escapeHTML(rank.unit)}`;
}

function awaitingList(board) {
  const list = document.getElementById("awaiting");
  if (!board.awaiting.length) {
    list.innerHTML = '<li class="muted">No runs awaiting re-processing.</li>';
    return;
  }
  list.innerHTML = board.awaiting.map((a) =>
    `<li data-run="${escapeHTML(a.run_id)}"><a href="/runs/${encodeURIComponent(a.run_id)}">${escapeHTML(a.run_id)}</a>` +
    ` · ${escapeHTML(a.controller || "")} · seed ${escapeHTML(a.seed ?? "–")}` +
    ` · energy ${escapeHTML(a.energy_version || "–")}, queries ${escapeHTML(a.query_version || "–")}` +
    ` — <span class="stale-mark">${escapeHTML(a.note)}</span></li>`).join("");
}

// "0.67" for tau; "–" with the reason as a tooltip when it is null.
function tauCell(row) {
  if (row.tau === null || row.tau === undefined) {
    return `<td class="num tau" title="${escapeHTML(row.reason || "")}">–</td>`;
  }
  return `<td class="num tau">${escapeHTML(fmt(row.tau, 2))}</td>`;
}

function pValueText(p) {
  if (p === null || p === undefined) return "–";
  return p < 0.001 ? "< 0.001" : fmt(p, 3);
}

function winnerCell(row, byId) {
  if (row.same_top === null || row.same_top === undefined) return '<td class="same-top">–</td>';
  if (row.same_top) return '<td class="same-top">yes</td>';
  const top = byId.get(row.top_entry_id);
  const name = top ? `${top.controller} ${shownParams(top)}`.trim() : row.top_entry_id;
  return `<td class="same-top">no: <a class="entry-link" href="/entries/${encodeURIComponent(row.top_entry_id)}">` +
    `${escapeHTML(name)}</a> wins</td>`;
}

function agreementTable(board) {
  const agreement = board.agreement;
  document.getElementById("agreement-reference").textContent = agreement.reference;
  document.getElementById("agreement-min").textContent = String(agreement.min_entries);
  const byId = new Map(board.entries.map((e) => [e.entry_id, e]));
  const body = document.querySelector("#agreement tbody");
  body.innerHTML = agreement.rows.map((row) =>
    `<tr data-distribution="${escapeHTML(row.distribution_id)}" class="${row.is_fleet_mix ? "fleet-mix" : "per-class"}">` +
    `<td><a href="?distribution=${encodeURIComponent(row.distribution_id)}" title="${escapeHTML(row.title)}">` +
    `${escapeHTML(row.distribution_id)}</a>${row.is_fleet_mix ? ' <span class="badge">fleet mix</span>' : ""}</td>` +
    `<td>${escapeHTML(row.family_id)}</td>${tauCell(row)}` +
    `<td class="num p-value">${escapeHTML(pValueText(row.p_value))}</td>` +
    `<td class="num n-entries">${escapeHTML(row.n_entries)}</td>${winnerCell(row, byId)}</tr>`).join("");
  body.parentElement.dataset.loaded = String(agreement.rows.length);
}

function render(board) {
  const threshold = fmt(board.drop_threshold_pct, 0);
  document.querySelectorAll(".drop-threshold").forEach((el) => { el.textContent = threshold; });
  const flags = board.columns.filter((c) => c.role === "flag")
    .map((c, i) => ({ ...c, ...FLAG_STYLES[i % FLAG_STYLES.length] }));
  flagLegend(flags);
  const measured = board.columns.find((c) => c.name === "measured_penetration");
  // The ranked figure and the changes against the baseline; the entry page lists every interval.
  const shown = board.columns.filter((c) => c.role === "rank" || (c.role === "show" && c.signed));
  const rank = board.columns.find((c) => c.role === "rank");
  baselineLine(board, rank);
  awaitingList(board);
  agreementTable(board);
  const columns = [
    { title: "Rank", className: "dt-right rank" },
    { title: "Controller" },
    { title: "Penetration [%] requested / measured", className: "dt-right" },
    { title: "n", className: "dt-right" },
    ...shown.map((c) => ({ title: c.header, className: "dt-right" })),
    { title: "Flags", className: "dt-left" },
    { title: "Reproduced" },
    { title: "Entry", orderable: false },
    { title: "Compare", orderable: false, searchable: false },
  ].map((c) => ({ ...c, render: pick }));
  const rows = board.entries.map((e) => [
    cell(escapeHTML(e.band_label), e.rank),
    cell(controllerCell(e), `${e.controller} ${paramsText(e.params)}`),
    cell(penetrationCell(e, measured), e.penetration),
    cell(String(e.n), e.n),
    ...shown.map((c) => cell(intervalHTML(e[c.name], c), e[c.name] ? e[c.name].value : null)),
    cell(flagsCell(e, flags, threshold), (e.inflow_drop ? 2 : 0) + (e.speed_drop ? 1 : 0)),
    cell(`<span class="reproduction">${escapeHTML(reproductionText(e.reproduction))}</span>`,
      reproductionText(e.reproduction)),
    cell(entryLink(e, "runs"), e.entry_id),
    cell(`<input type="checkbox" class="compare-pick" value="${escapeHTML(e.run_ids[0])}" ` +
      `data-entry="${escapeHTML(e.entry_id)}" aria-label="${escapeHTML(compareLabel(e))}">`, ""),
  ]);
  if (dataTable) {
    dataTable.destroy();
    table.replaceChildren(); // the next table builds its own header from the columns
  }
  dataTable = new DataTable(table, {
    data: rows, columns, order: [[0, "asc"]], pageLength: 25,
    createdRow: (tr, data, index) => { tr.dataset.entry = board.entries[index].entry_id; },
  });
  table.dataset.loaded = String(rows.length);
}

async function load() {
  const url = `${table.dataset.api}?distribution=${encodeURIComponent(select.value)}`;
  render(await getJSON(url));
}

document.getElementById("compare-button").addEventListener("click", () => {
  const picked = [...document.querySelectorAll(".compare-pick:checked")].map((box) => box.value);
  if (picked.length < 2) {
    document.getElementById("compare-hint").textContent = "pick two or more entries to compare";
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
