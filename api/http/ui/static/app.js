// contactlab web UI: plain ES modules, no build step. Every rule lives on the server; these
// files only call the API (/api/v1) and draw what it returns. app.js routes between pages;
// run.js is the run view (plot.js, regions.js, labels.js), upload.js the resumable upload,
// models.js the models page.
// Markup goes through markup.js's `html` tag only (see there why).

import { getJson, logout, path, say, setToken, token } from "./api.js";
import { html, show } from "./markup.js";
import { renderModels } from "./models.js";
import { LABELS } from "./palette.js";
import { renderRun } from "./run.js";
import { clock } from "./time.js";
import { ingested, resumableUpload } from "./upload.js";

const view = document.getElementById("view");
document.getElementById("logout").onclick = logout;

async function route() {
  say("");
  document.getElementById("logout").hidden = !token();
  const [, page, id] = location.hash.split("/");
  if (!token() || page === "login") return renderLogin();
  try {
    if (page === "run") return await renderRun(view, id);
    if (page === "datasets") return await renderDatasets();
    if (page === "models") return await renderModels(view);
    return await renderRuns();
  } catch (err) { say(err.message, "error"); }
}
window.addEventListener("hashchange", route);
window.addEventListener("load", route);

function renderLogin() {
  show(view, html`<h2>Log in</h2>
    <p>Paste an API token (<code>contactlab token create --role labeler</code>).</p>
    <form id="login"><input id="token" size="60" placeholder="cl_…" autofocus> <button>Log in</button></form>`);
  document.getElementById("login").onsubmit = async (event) => {
    event.preventDefault();
    setToken(document.getElementById("token").value.trim());
    try { await getJson("/runs"); location.hash = "#/runs"; route(); }
    catch (err) { logout(); say(err.message, "error"); }
  };
}

const CONTACT_LABELS = LABELS.filter((l) => l !== "non_contact");  // what a CSV's 1s may be
const fileName = (source) => source.split(/[\\/]/).pop();
const recorded = (ns) => new Date(ns / 1e6).toISOString().slice(0, 19).replace("T", " ");

async function renderRuns() {
  const runs = await getJson("/runs");
  const rows = runs.map((r) => html`<tr class="clickable" data-run="${r.run_id}">
      <td>${r.filename ?? fileName(r.source)}</td><td>${r.robot}</td><td>${recorded(r.t_start_ns)} UTC</td>
      <td>${clock((r.t_end_ns - r.t_start_ns) / 1e9)}</td>
      <td>${r.quality.source_rate_hz.toFixed(0)} Hz, jitter ${r.quality.jitter_us.toFixed(0)} µs,
          ${r.quality.dropouts} dropped, ${r.quality.segments} segment(s)</td>
      <td>${(100 * r.labelled_fraction).toFixed(0)} %</td><td>${r.windows}</td><td>${r.topic}</td>
      <td><code>${r.run_id}</code></td></tr>`);
  show(view, html`<h2>Runs</h2>
    <form id="upload"><input type="file" id="file" accept=".bag,.mcap,.zip,.tar,.csv">
      <label title="what a 1 in the label column of one of the paper's authors' .csv recordings stands for (its 0s: non_contact)">contact label
        <select id="contact-label"><option value="">none</option>
          ${CONTACT_LABELS.map((l) => html`<option>${l}</option>`)}</select></label>
      <button>Upload</button> <progress id="upload-progress" value="0" max="1" hidden></progress>
      <span id="upload-state"></span></form>
    <table><thead><tr><th>file</th><th>robot</th><th>recorded</th><th>duration</th><th>quality</th>
      <th>labelled</th><th>windows</th><th>topic</th><th>run</th></tr></thead><tbody>${rows}</tbody></table>`);
  view.querySelectorAll("tr[data-run]").forEach((tr) => {
    tr.onclick = () => { location.hash = `#/run/${tr.dataset.run}`; };
  });
  document.getElementById("upload").onsubmit = uploadLog;
}

async function uploadLog(event) {
  event.preventDefault();
  const file = document.getElementById("file").files[0];
  if (!file) return;
  const bar = document.getElementById("upload-progress");
  const state = document.getElementById("upload-state");
  bar.hidden = false;
  let fraction = 0;
  const progress = (f, resumed) => {
    fraction = f;
    bar.value = f;
    state.textContent = `${resumed ? "resuming at" : "uploaded"} ${(100 * f).toFixed(0)} %`;
  };
  try {
    // The form field POST /runs and the tus metadata both take; validated by the server.
    const fields = { contact_label: document.getElementById("contact-label").value };
    const jobId = await resumableUpload(file, fields, progress);
    state.textContent = "ingesting…";
    const runIds = await ingested(jobId, (p) => { bar.value = p; });
    say(`ingested run ${runIds.join(", ")}`);
    renderRuns();
  } catch (err) {
    const where = fraction > 0 && fraction < 1 ? ` at ${(100 * fraction).toFixed(0)} %: choose the file and upload again to resume` : "";
    say(`upload stopped${where}: ${err.message}`, "error");
  }
}

async function renderDatasets() {
  const datasets = await getJson("/datasets");
  const tables = [];
  for (const d of datasets) {
    const versions = await getJson(`/datasets/${path(d.name)}/versions`);
    const rows = versions.map((v) => html`<tr><td>${v.version}</td><td>${v.windows}</td>
        <td>${v.splits.train}</td><td>${v.splits.test}</td>
        ${LABELS.map((l) => html`<td>${v.counts[l]} <small>(${v.counts_by_split.train[l]}/${v.counts_by_split.test[l]})</small></td>`)}
        <td>${v.excluded_ambiguous}</td><td>${v.inputs.label_revision}</td></tr>`);
    tables.push(html`<h3>${d.name}</h3><table><tr><th>version</th><th>windows</th><th>train</th><th>test</th>
      ${LABELS.map((l) => html`<th>${l}</th>`)}<th>ambiguous</th><th>label revision</th></tr>${rows}</table>`);
  }
  show(view, html`<h2>Datasets</h2>${datasets.length ? tables : html`<p>No dataset versions yet.</p>`}`);
}
