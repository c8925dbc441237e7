// Reading the JSON API: the pages use exactly the endpoints API users get.

// The API's path prefix (/api/v1), rendered into every page from wavebench.web.paths.API_PREFIX.
export const API = document.querySelector('meta[name="wavebench-api"]').content;

export async function getJSON(url) {
  const response = await fetch(url, { headers: { Accept: "application/json" } });
  const body = await response.json();
  if (!response.ok) {
    const message = body && body.error ? body.error.message : response.statusText;
    throw new Error(`${response.status}: ${message}`);
  }
  return body;
}

export function fmt(value, digits = 2) {
  if (value === null || value === undefined) return "–";
  if (typeof value === "string") return value;
  if (Number.isNaN(value)) return "–";
  return Number(value).toFixed(digits);
}

export function signed(value, digits = 1) {
  if (value === null || value === undefined) return "–";
  const text = Number(value).toFixed(digits);
  return value > 0 ? `+${text}` : text;
}

export function paramsText(params) {
  const entries = Object.entries(params || {});
  if (!entries.length) return "";
  return entries.map(([k, v]) => `${k}=${v}`).join(", ");
}

// Where a problem is: "file run.csv, row 12, column speed" (the parts it has), or "".
export function problemWhere(p) {
  return [p.file ? `file ${p.file}` : null, p.row !== null && p.row !== undefined ? `row ${p.row}` : null,
    p.column ? `column ${p.column}` : null].filter(Boolean).join(", ");
}

export function problemText(p) {
  const where = problemWhere(p);
  return where ? `${where}: ${p.message}` : String(p.message);
}

// A <ul class="error problems"> of problems ({message, file, row, column}), built as text nodes:
// file names and messages are the submitter's and never parsed as HTML.
export function problemList(problems) {
  const list = document.createElement("ul");
  list.className = "error problems";
  for (const p of problems || []) {
    const item = document.createElement("li");
    item.className = "problem";
    const where = problemWhere(p);
    if (where) {
      const place = document.createElement("span");
      place.className = "where";
      place.textContent = where;
      item.append(place, ": ");
    }
    item.append(String(p.message));
    list.append(item);
  }
  return list;
}

export function escapeHTML(text) {
  const div = document.createElement("div");
  div.textContent = text === null || text === undefined ? "" : String(text);
  return div.innerHTML;
}

// An interval dict {value, low, high} of a registry column as text: "19.25 [18.9, 19.6]"; the ends
// with one digit fewer than the value; no brackets without an interval (one seed).
export function intervalParts(interval, column) {
  if (!interval || interval.value === null || interval.value === undefined) return { value: "–", range: "" };
  const scale = column.scale ?? 1;
  const digits = column.decimals ?? 2;
  const show = (x, d) => (column.signed ? signed(x * scale, d) : fmt(x * scale, d));
  const value = show(interval.value, digits);
  if (interval.low === null || interval.low === undefined) return { value, range: "" };
  const ends = Math.max(digits - 1, 0);
  return { value, range: `[${show(interval.low, ends)}, ${show(interval.high, ends)}]` };
}

export function intervalHTML(interval, column) {
  const { value, range } = intervalParts(interval, column);
  const title = interval && interval.method !== "none" ? ` title="95 % interval (${escapeHTML(interval.method)})"` : "";
  return `<span class="value">${escapeHTML(value)}</span>` +
    (range ? ` <span class="interval"${title}>${escapeHTML(range)}</span>` : "");
}

// The reproduction summary of an entry: "2 reproduced · 1 not checked".
export function reproductionText(summary) {
  if (!summary) return "–";
  const parts = [["reproduced", "reproduced"], ["not_reproduced", "not reproduced"],
    ["not_checked", "not checked"], ["pending", "pending"]]
    .filter(([key]) => summary[key] > 0).map(([key, words]) => `${summary[key]} ${words}`);
  return parts.length ? parts.join(" · ") : "–";
}
