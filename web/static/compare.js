// Compare page: KPIs of {API}/compare?runs=... in one table and each run's time-space diagram.
import { API, escapeHTML, fmt, getJSON, paramsText } from "/static/api.js";
import { drawTimespace } from "/static/plots.js";

const root = document.getElementById("compare");
const laneSelect = document.getElementById("lane");

function table(data) {
  const head = ["<tr><th>KPI</th>"].concat(data.runs.map((r) =>
    `<th><a href="/runs/${encodeURIComponent(r.run_id)}">${escapeHTML(r.metadata.controller)}</a>` +
    `<div class="muted">${escapeHTML(paramsText(r.metadata.params))}</div></th>`)).join("") + "</tr>";
  const names = data.kpis;
  const body = names.map((k) => `<tr><th>${escapeHTML(k.label)}${k.unit ? ` [${escapeHTML(k.unit)}]` : ""}</th>` +
    data.runs.map((r) => {
      const found = r.kpis.find((x) => x.name === k.name);
      const value = found ? found.value : null;
      return `<td class="num">${escapeHTML(Number.isInteger(value) ? String(value) : fmt(value, 3))}</td>`;
    }).join("") + "</tr>").join("");
  document.querySelector("#compare-kpis thead").innerHTML = head;
  document.querySelector("#compare-kpis tbody").innerHTML = body;
}

async function drawLane(data, lane) {
  const grid = document.getElementById("compare-plots");
  grid.innerHTML = data.runs.map((r, i) => `<div><h3>${escapeHTML(r.metadata.controller)}</h3>` +
    `<div id="ts-${i}" class="plot"></div></div>`).join("");
  const diagrams = await Promise.all(data.runs.map((r) =>
    getJSON(`${API}/runs/${encodeURIComponent(r.run_id)}/plots/timespace?lane=${lane}`)));
  const top = Math.max(...diagrams.map((d) => d.speed_max));  // one colour scale for all runs
  await Promise.all(diagrams.map((ts, i) =>
    drawTimespace(`ts-${i}`, { ...ts, speed_max: top }, `${data.runs[i].run_id}, lane ${lane}`)));
  root.dataset.drawn = "true";
}

async function main() {
  const data = await getJSON(root.dataset.api);
  table(data);
  const lanes = [...new Set(data.runs.flatMap((r) => r.lanes))].sort((a, b) => a - b);
  laneSelect.innerHTML = lanes.map((l) => `<option value="${l}">${l}</option>`).join("");
  laneSelect.addEventListener("change", () => drawLane(data, laneSelect.value));
  await drawLane(data, lanes[0] ?? 0);
}

main().catch((error) => {
  root.insertAdjacentHTML("afterbegin", `<p class="error">${escapeHTML(error.message)}</p>`);
});
