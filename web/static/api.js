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

export function escapeHTML(text) {
  const div = document.createElement("div");
  div.textContent = text === null || text === undefined ? "" : String(text);
  return div.innerHTML;
}
