// Submit page: multipart upload with XHR progress, then following the run's status URL.
import { API, getJSON, problemList, problemText } from "/static/api.js";

const form = document.getElementById("submit-form");
const progress = document.getElementById("upload-progress");
const statusBox = document.getElementById("submit-status");
const POLL_MS = 1000;
const POLL_LIMIT = 600;

function upload(data, token) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", `${API}/runs`);
    xhr.setRequestHeader("Authorization", `Bearer ${token}`);
    xhr.setRequestHeader("Accept", "application/json");
    xhr.upload.addEventListener("progress", (event) => {
      if (event.lengthComputable) progress.value = (100 * event.loaded) / event.total;
    });
    xhr.addEventListener("load", () => {
      let body = null;
      try { body = JSON.parse(xhr.responseText); } catch { body = null; }
      if (xhr.status === 202) resolve(body);
      else if (body && body.error) {
        const problems = (body.error.problems || []).map(problemText);
        reject(new Error([`${xhr.status}: ${body.error.message}`, ...problems].join("\n")));
      } else reject(new Error(`HTTP ${xhr.status}`));
    });
    xhr.addEventListener("error", () => reject(new Error("the upload failed (network error)")));
    xhr.send(data);
  });
}

async function follow(accepted) {
  for (let i = 0; i < POLL_LIMIT; i += 1) {
    const run = await getJSON(accepted.status_url);
    statusBox.dataset.status = run.status;
    const link = document.createElement("a");
    link.id = "run-link";
    link.href = accepted.run_url;
    link.textContent = run.run_id;
    statusBox.replaceChildren("Run ", link, `: ${run.status}`);
    if (run.status === "rejected" || run.status === "failed") {
      statusBox.append(problemList(run.reasons)); // each with its file, row and column
      return;
    }
    if (run.status === "done") return;
    await new Promise((resolve) => { setTimeout(resolve, POLL_MS); });
  }
}

form.addEventListener("submit", async (event) => {
  event.preventDefault();
  const data = new FormData(form);
  const token = data.get("token");
  data.delete("token");
  for (const name of ["scenario_id", "controller", "params", "penetration", "notes"]) {
    if (!String(data.get(name) || "").trim()) data.delete(name);  // left empty: read from the file
  }
  progress.hidden = false;
  progress.value = 0;
  statusBox.textContent = "uploading…";
  delete statusBox.dataset.status;
  try {
    const accepted = await upload(data, token);
    progress.value = 100;
    await follow(accepted);
  } catch (error) {
    statusBox.dataset.status = "error";
    const text = document.createElement("span");
    text.className = "error multiline"; // one line per problem (white-space: pre-line)
    text.textContent = error.message;
    statusBox.replaceChildren(text);
  }
});
