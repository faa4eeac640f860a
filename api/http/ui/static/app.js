// contactlab web UI: plain ES module, no build step. Every rule lives on the server;
// this file only calls the API (/api/v1) and draws what it returns.
//
// Markup is written only through the `html` template tag below, which escapes every value put
// into it: robot names, topics, dataset and model names come from other users and must never
// become markup in an admin's browser. The server's Content-Security-Policy is the second wall.

const API = "/api/v1";
const LABELS = ["non_contact", "intentional_link5", "intentional_link6", "incidental_link5", "incidental_link6"];
const COLORS = ["#9aa5b1", "#2a9d8f", "#52b788", "#e76f51", "#d62828"];
const CLASS_COLORS = { non_contact: "#9aa5b1", intentional: "#2a9d8f", collision: "#d62828" };
const GROUPS = ["tau_J", "tau_ext", "e", "e_dot"];
const GROUP_TITLES = ["τ_J (Nm)", "τ_ext (Nm)", "e = q_d − q (rad)", "ė (rad/s)"];
const view = document.getElementById("view");

// ---- markup ---------------------------------------------------------------------------
class Html { constructor(text) { this.text = text; } }
const ENTITIES = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };
const escape = (value) => String(value ?? "").replace(/[&<>"']/g, (c) => ENTITIES[c]);
const markup = (value) =>
  value instanceof Html ? value.text : Array.isArray(value) ? value.map(markup).join("") : escape(value);

// html`<td>${x}</td>`: the literal parts are markup, every ${value} is text (escaped), unless
// it is itself an html`` result (or an array of them).
function html(literals, ...values) {
  return new Html(literals.reduce((out, literal, i) => out + markup(values[i - 1]) + literal));
}

function show(element, content) {
  if (!(content instanceof Html)) throw new TypeError("show() takes html`` markup only");
  element.innerHTML = content.text;
}

const path = encodeURIComponent;  // for names put into API paths

// ---- API access -----------------------------------------------------------------------
// The token lives in this tab's sessionStorage: gone when the tab closes, and not shared
// with other tabs (localStorage would keep it on disk for any script on the origin to find).
const TOKEN_KEY = "contactlab-token";
const token = () => sessionStorage.getItem(TOKEN_KEY);

async function api(path, options = {}) {
  const headers = { Authorization: `Bearer ${token()}`, ...(options.headers || {}) };
  if (options.json !== undefined) {
    headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(options.json);
  }
  const response = await fetch(API + path, { ...options, headers });
  if (response.status === 401) { logout(); throw new Error("please log in"); }
  if (!response.ok) {
    const body = await response.json().catch(() => ({}));
    const detail = typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
    throw new Error(detail || response.statusText);
  }
  return response.status === 204 ? null : response;
}
const getJson = async (path) => (await api(path)).json();

function say(text, kind = "ok") {
  const box = document.getElementById("message");
  box.textContent = text;
  box.className = text ? kind : "";
}

function logout() {
  sessionStorage.removeItem(TOKEN_KEY);
  location.hash = "#/login";
}
document.getElementById("logout").onclick = logout;

// ---- routing --------------------------------------------------------------------------
async function route() {
  say("");
  document.getElementById("logout").hidden = !token();
  const [, page, id] = location.hash.split("/");
  if (!token() || page === "login") return renderLogin();
  try {
    if (page === "run") return await renderRun(id);
    if (page === "datasets") return await renderDatasets();
    if (page === "models") return await renderModels();
    return await renderRuns();
  } catch (err) { say(err.message, "error"); }
}
window.addEventListener("hashchange", route);
window.addEventListener("load", route);

// ---- login ----------------------------------------------------------------------------
function renderLogin() {
  show(view, html`<h2>Log in</h2>
    <p>Paste an API token (<code>contactlab token create --role labeler</code>).</p>
    <form id="login"><input id="token" size="60" placeholder="cl_…" autofocus> <button>Log in</button></form>`);
  document.getElementById("login").onsubmit = async (event) => {
    event.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, document.getElementById("token").value.trim());
    try { await getJson("/runs"); location.hash = "#/runs"; route(); }
    catch (err) { sessionStorage.removeItem(TOKEN_KEY); say(err.message, "error"); }
  };
}

// ---- runs -----------------------------------------------------------------------------
async function renderRuns() {
  const runs = await getJson("/runs");
  const rows = runs.map((r) => html`<tr class="clickable" data-run="${r.run_id}">
      <td>${r.run_id}</td><td>${r.robot}</td><td>${((r.t_end_ns - r.t_start_ns) / 1e9).toFixed(1)} s</td>
      <td>${r.quality.source_rate_hz.toFixed(0)} Hz, jitter ${r.quality.jitter_us.toFixed(0)} µs,
          ${r.quality.dropouts} dropped, ${r.quality.segments} segment(s)</td>
      <td>${(100 * r.labelled_fraction).toFixed(0)} %</td><td>${r.windows}</td><td>${r.topic}</td></tr>`);
  show(view, html`<h2>Runs</h2>
    <form id="upload"><input type="file" id="file" accept=".bag,.mcap,.zip,.tar">
      <button>Upload</button> <progress id="upload-progress" value="0" max="1" hidden></progress>
      <span id="upload-state"></span></form>
    <table><thead><tr><th>run</th><th>robot</th><th>duration</th><th>quality</th><th>labelled</th>
      <th>windows</th><th>topic</th></tr></thead><tbody>${rows}</tbody></table>`);
  view.querySelectorAll("tr[data-run]").forEach((tr) => {
    tr.onclick = () => { location.hash = `#/run/${tr.dataset.run}`; };
  });
  document.getElementById("upload").onsubmit = uploadLog;
}

function uploadLog(event) {
  event.preventDefault();
  const file = document.getElementById("file").files[0];
  if (!file) return;
  const bar = document.getElementById("upload-progress");
  const state = document.getElementById("upload-state");
  bar.hidden = false;
  const form = new FormData();
  form.append("file", file);
  const xhr = new XMLHttpRequest();  // fetch has no upload progress
  xhr.open("POST", `${API}/runs`);
  xhr.setRequestHeader("Authorization", `Bearer ${token()}`);
  xhr.upload.onprogress = (e) => { if (e.lengthComputable) bar.value = e.loaded / e.total; };
  xhr.onload = async () => {
    const body = JSON.parse(xhr.responseText || "{}");
    if (xhr.status !== 202) { say(body.detail || xhr.statusText, "error"); return; }
    state.textContent = "ingesting…";
    for (;;) {
      const job = await getJson(`/jobs/${body.job_id}`);
      bar.value = job.progress;
      if (job.state === "failed") { say(job.error, "error"); return; }
      if (job.state === "succeeded") { say(`ingested run ${job.result.run_ids.join(", ")}`); renderRuns(); return; }
      await new Promise((r) => setTimeout(r, 300));
    }
  };
  xhr.send(form);
}

// ---- the run view: plots, labels, keyboard ---------------------------------------------
const run = { info: null, labels: [], start: 0, end: 0, selection: null, selected: null, undo: [], plot: null, champion: null };
const toX = (ns) => (ns - run.info.t_start_ns) / 1e9;  // seconds since the run's start
const toNs = (x) => Math.round(run.info.t_start_ns + x * 1e9);

async function renderRun(runId) {
  run.info = await getJson(`/runs/${path(runId)}`);
  run.start = run.info.t_start_ns;
  run.end = run.info.t_end_ns;
  run.selection = run.selected = null;
  run.undo = [];
  run.champion = await getJson("/models/contact-3class/champion").catch(() => null);
  const legend = LABELS.map((l, i) => html`<span><i></i>${i + 1} ${l}</span>`);
  show(view, html`<h2>Run ${runId} <small>${run.info.robot}, ${run.info.topic}</small></h2>
    <div class="legend">${legend}</div>
    <div class="keys">Drag across the plot to select a time range, then press 1–5 to label it. Click a
      label to select it: 1–5 relabels, Delete removes. u: undo · ←/→: pan · +/−: zoom · n: next unlabelled stretch.
      ${run.champion ? html`Strip on top: predictions of contact-3class v${run.champion.version}.` : ""}</div>
    <div id="plot"></div>`);
  // Colours through the CSSOM: the CSP forbids inline style attributes.
  view.querySelectorAll(".legend i").forEach((swatch, i) => { swatch.style.background = COLORS[i]; });
  run.plot = document.getElementById("plot");
  await refreshLabels();
  await drawSignals();
  run.plot.on("plotly_selected", onSelected);
  // A plain click (no drag) selects the label under the mouse; in select mode Plotly reports
  // clicks only on data points, so read the time off the x axis directly.
  let downX = null;
  run.plot.addEventListener("mousedown", (event) => { downX = event.clientX; });
  run.plot.addEventListener("click", (event) => {
    if (downX !== null && Math.abs(event.clientX - downX) > 3) return;  // the end of a drag
    const xa = run.plot._fullLayout.xaxis;
    const px = event.clientX - run.plot.getBoundingClientRect().left - xa._offset;
    if (px >= 0 && px <= xa._length) selectLabelAt(toNs(xa.p2d(px)));
  });
  run.plot.on("plotly_relayout", onRelayout);
}

async function refreshLabels() {
  run.labels = await getJson(`/runs/${run.info.run_id}/labels`);
}

async function drawSignals() {
  const query = `start_ns=${run.start}&end_ns=${run.end}&max_points=1500`;
  const signals = await getJson(`/runs/${run.info.run_id}/signals?${query}`);
  const x = signals.t_ns.map(toX);
  const traces = [];
  GROUPS.forEach((group, g) => {
    for (let j = 1; j <= 7; j++) {
      traces.push({ x, y: signals.channels[`${group}_${j}`], type: "scatter", mode: "lines",
        name: `joint ${j}`, legendgroup: `joint${j}`, showlegend: g === 0,
        xaxis: "x", yaxis: g === 0 ? "y" : `y${g + 1}`, line: { width: 1 } });
    }
  });
  const layout = {
    margin: { t: 40, l: 60, r: 20, b: 40 }, dragmode: "select", selectdirection: "h",
    legend: { orientation: "h", y: -0.06, groupclick: "togglegroup" },
    xaxis: { title: { text: "s since the run's start" }, range: [toX(run.start), toX(run.end)], anchor: "y4" },
    shapes: [...labelShapes(), ...await predictionShapes()],
  };
  GROUPS.forEach((_, g) => {
    const top = 1 - g * 0.25;
    layout[g === 0 ? "yaxis" : `yaxis${g + 1}`] = {
      title: { text: GROUP_TITLES[g] }, domain: [top - 0.23, top], fixedrange: true,
    };
  });
  await Plotly.react(run.plot, traces, layout, { scrollZoom: true, displaylogo: false, responsive: true });
}

function labelShapes() {
  return run.labels.map((l) => ({
    type: "rect", xref: "x", yref: "paper", x0: toX(l.start_ns), x1: toX(l.end_ns), y0: 0, y1: 1,
    fillcolor: COLORS[LABELS.indexOf(l.label)], opacity: l.label_id === run.selected ? 0.45 : 0.22,
    line: { width: l.label_id === run.selected ? 2 : 0 }, layer: "below",
  }));
}

async function predictionShapes() {
  if (!run.champion) return [];
  const query = `model=contact-3class&start_ns=${run.start}&end_ns=${run.end}`;
  const predictions = await getJson(`/runs/${run.info.run_id}/predictions?${query}`).catch(() => []);
  return predictions.map((p) => ({
    type: "rect", xref: "x", yref: "paper", x0: toX(p.t_start_ns), x1: toX(p.t_end_ns),
    y0: 1.005, y1: 1.03, fillcolor: CLASS_COLORS[p.predicted] || "#999", line: { width: 0 },
  }));
}

function redrawShapes() {
  predictionShapes().then((p) => Plotly.relayout(run.plot, { shapes: [...labelShapes(), ...p] }));
}

function onSelected(event) {
  const range = event && event.range && event.range.x;
  const box = (run.plot.layout.selections || []).slice(-1)[0];
  const xs = range || (box && [box.x0, box.x1]);
  if (!xs) return;
  const [a, b] = [Math.min(...xs), Math.max(...xs)];
  run.selection = { start_ns: toNs(a), end_ns: toNs(b) };
  run.selected = null;
  say(`selected ${a.toFixed(3)}–${b.toFixed(3)} s: press 1–5 to label`);
}

function selectLabelAt(ns) {
  const hit = run.labels.find((l) => l.start_ns <= ns && ns < l.end_ns);
  run.selected = hit ? hit.label_id : null;
  run.selection = null;
  if (hit) say(`label ${hit.label} selected: 1–5 relabels, Delete removes`);
  redrawShapes();
}

let refetch = null;
function onRelayout(change) {
  const a = change["xaxis.range[0]"], b = change["xaxis.range[1]"];
  if (a === undefined || b === undefined) return;
  run.start = toNs(a);
  run.end = toNs(b);
  clearTimeout(refetch);  // zooming fetches the detail of the new range, once it settles
  refetch = setTimeout(drawSignals, 250);
}

async function act(doIt, undoIt, message) {
  try {
    await doIt();
    run.undo.push(undoIt);
    await refreshLabels();
    redrawShapes();
    say(message);
  } catch (err) { say(err.message, "error"); }
}

async function labelSelection(label) {
  const base = `/runs/${run.info.run_id}/labels`;
  if (run.selected) {
    const old = run.labels.find((l) => l.label_id === run.selected);
    const id = run.selected;
    return act(() => api(`${base}/${id}`, { method: "PATCH", json: { label } }),
      () => api(`${base}/${id}`, { method: "PATCH", json: { label: old.label } }), `relabelled as ${label}`);
  }
  if (!run.selection) return say("select a time range first", "error");
  let created = null;
  const body = { ...run.selection, label };
  return act(async () => { created = await (await api(base, { method: "POST", json: body })).json(); },
    () => api(`${base}/${created.label_id}`, { method: "DELETE" }), `labelled ${label}`);
}

async function deleteSelected() {
  if (!run.selected) return;
  const old = run.labels.find((l) => l.label_id === run.selected);
  const base = `/runs/${run.info.run_id}/labels`;
  run.selected = null;
  return act(() => api(`${base}/${old.label_id}`, { method: "DELETE" }),
    () => api(base, { method: "POST", json: { start_ns: old.start_ns, end_ns: old.end_ns, label: old.label } }),
    "label deleted");
}

async function undo() {
  const step = run.undo.pop();
  if (!step) return say("nothing to undo");
  try { await step(); await refreshLabels(); redrawShapes(); say("undone"); }
  catch (err) { say(err.message, "error"); }
}

function setRange(start, end) {
  const span = run.info.t_end_ns - run.info.t_start_ns;
  start = Math.max(run.info.t_start_ns, start);
  end = Math.min(run.info.t_start_ns + span, end);
  Plotly.relayout(run.plot, { "xaxis.range": [toX(start), toX(end)] });
}

function nextUnlabelled() {
  const sorted = [...run.labels].sort((a, b) => a.start_ns - b.start_ns);
  let cursor = run.start;
  for (const l of sorted) {
    if (l.end_ns <= cursor) continue;
    if (l.start_ns > cursor + 5e6) break;  // a gap of more than a sample
    cursor = l.end_ns;
  }
  if (cursor >= run.info.t_end_ns) return say("everything after this point is labelled");
  const width = run.end - run.start;
  setRange(cursor - width * 0.1, cursor + width * 0.9);
}

document.addEventListener("keydown", (event) => {
  if (!location.hash.startsWith("#/run/") || event.target.tagName === "INPUT") return;
  const width = run.end - run.start;
  if (event.key >= "1" && event.key <= "5") labelSelection(LABELS[Number(event.key) - 1]);
  else if (event.key === "Delete" || event.key === "Backspace") deleteSelected();
  else if (event.key === "u" || (event.key === "z" && event.ctrlKey)) undo();
  else if (event.key === "ArrowRight") setRange(run.start + width / 4, run.end + width / 4);
  else if (event.key === "ArrowLeft") setRange(run.start - width / 4, run.end - width / 4);
  else if (event.key === "+" || event.key === "=") setRange(run.start + width / 4, run.end - width / 4);
  else if (event.key === "-") setRange(run.start - width / 2, run.end + width / 2);
  else if (event.key === "n") nextUnlabelled();
});

// ---- datasets and models ----------------------------------------------------------------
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

async function image(path) {
  const blob = await (await api(path)).blob();  // images need the token too
  return URL.createObjectURL(blob);
}

async function renderModels() {
  const names = await getJson("/models");
  const tables = [];
  const pictures = [];
  for (const name of names) {
    const versions = await getJson(`/models/${path(name)}/versions`);
    const rows = versions.map((v) => html`<tr><td>${v.version}</td><td>${v.champion ? "★ champion" : ""}</td>
        <td>${v.tags.recipe || ""}</td><td>${v.tags.dataset}@${v.tags.dataset_version}</td>
        <td>${v.metrics.accuracy.toFixed(4)}</td><td>${v.metrics.contact_accuracy.toFixed(4)}</td>
        <td><code>${JSON.stringify(v.metrics.confusion_matrix)}</code></td></tr>`);
    pictures.push(...versions.filter((v) => v.champion).map((v) => [name, v.version]));
    tables.push(html`<h3>${name}</h3><table><tr><th>version</th><th>champion</th><th>recipe</th><th>dataset</th>
      <th>accuracy</th><th>contact accuracy</th><th>confusion (rows: true)</th></tr>${rows}</table>`);
  }
  show(view, names.length ? html`<h2>Models</h2>${tables}<div id="pictures"></div>`
    : html`<h2>Models</h2><p>No models yet.</p>`);
  for (const [name, version] of pictures) {
    for (const plot of ["confusion_matrix.png", "embedding_pca.png", "training_curves.png"]) {
      const img = document.createElement("img");
      img.className = "plot";
      img.alt = `${name} v${version} ${plot}`;
      img.src = await image(`/models/${path(name)}/versions/${version}/plots/${plot}`);
      document.getElementById("pictures").append(img);
    }
  }
}
