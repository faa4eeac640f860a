// The run view: the plot, the region list, labelling by keyboard, navigation.

import { download, getJson, path, say } from "./api.js";
import { LabelEditor } from "./labels.js";
import { html, paintSwatches, show } from "./markup.js";
import { CLASS_COLORS, LABELS, LABEL_COLORS } from "./palette.js";
import { RunPlot } from "./plot.js";
import { RegionList, dragEdges } from "./regions.js";
import { LabelNext, labelFor, spanOf } from "./suggestions.js";
import { clock, parseClock } from "./time.js";

let current = null;  // {info, plot, editor, regions, selection, selected} while a run view is open
const MODEL = "contact-3class";         // whose champion draws the strip
const SCORING_POLL_MS = 1000;           // how often a run still being scored asks again
const SCORING_DEADLINE_MS = 10 * 60e3;  // and for how long, before it stops asking

export async function renderRun(view, runId) {
  // The strip's requests need only the run's id: they start beside the run's own, so that the
  // strip is most often there for the plot's first drawing.
  const strip = firstPredictions(runId);
  const info = await getJson(`/runs/${path(runId)}`);
  const labelLegend = LABELS.map((l, i) => html`<span><i data-color="${l}"></i>${i + 1} ${l}</span>`);
  show(view, html`<h2>Run ${runId} <small>${info.robot}, ${info.topic}</small></h2>
    <div class="legend"><b>Labels</b> ${labelLegend}</div>
    <div class="legend" id="class-legend"></div>
    <div class="keys">Drag across the plot to select a time range, then press 1–5 to label it. Click a
      label to select it: 1–5 relabels, Delete removes; drag its edge to move it. u: undo · ←/→: pan ·
      +/−: zoom · 0: whole run · n: next unlabelled stretch · j: next suggestion to label · a: accept its class.</div>
    <div class="toolbar"><form id="jump"><label>Jump to <input id="jump-to" size="9" placeholder="m:ss"></label>
      <button>Go</button></form>
      <span>Export labels: <a href="#" id="export-csv">CSV</a> · <a href="#" id="export-json">JSON</a></span></div>
    <div class="run-view"><div id="plot"></div><aside id="regions"></aside></div>
    <div id="label-next"></div>`);
  paintSwatches(view, LABEL_COLORS);

  const plot = new RunPlot(document.getElementById("plot"), info);
  const editor = new LabelEditor(info);
  const regions = new RegionList(document.getElementById("regions"), info, jumpToLabel);
  current = { info, plot, editor, regions, selection: null, selected: null, next: null };
  // Nothing waits on the model: the signals and labels draw when they come, the strip when it
  // comes, and the label next list once the champion's predictions are there (it ranks them).
  strip.then(async (first) => {
    if (!first || current?.info !== info) return;
    const champion = await predictions(info, first);
    if (champion && current?.info === info) labelNext(info, champion);
  });
  await Promise.all([editor.refresh().then(drawLabels), plot.open()]);
  wire(plot, info);
}

// The champion's predictions over the whole run, asked only where the model exists, so that
// a run view without one logs no failed request: {answer}, {error}, or null (no model).
async function firstPredictions(runId) {
  try {
    if (!(await getJson("/models")).includes(MODEL)) return null;
  } catch { return null; }
  return getJson(predictionsOf(runId)).then((answer) => ({ answer }), (error) => ({ error }));
}
const predictionsOf = (runId) => `/runs/${path(runId)}/predictions?model=${path(MODEL)}`;

// The strip: drawn when the champion's predictions are there. A run the worker is still
// scoring answers 202 with its job: "scoring…" is shown and the job asked after, with a
// deadline. The champion ({name, version}) once the strip is drawn, else null.
async function predictions(info, first) {
  const legend = document.getElementById("class-legend");
  const state = (text) => { const el = document.getElementById("strip-state"); if (el) el.textContent = text; };
  const ask = () => getJson(predictionsOf(info.run_id));
  const deadline = Date.now() + SCORING_DEADLINE_MS;
  try {
    if (first.error) throw first.error;
    let answer = first.answer;
    const champion = { name: answer.model ?? MODEL, version: answer.version };
    show(legend, html`<b>Strip on top: ${champion.name} v${champion.version}</b>
      ${Object.keys(CLASS_COLORS).map((c) => html`<span><i data-color="${c}"></i>${c}</span>`)}
      <span id="strip-state"></span>`);
    paintSwatches(legend, CLASS_COLORS);
    while (answer.status === "scoring") {
      state(`scoring… ${answer.state === "running" ? `${Math.round(100 * answer.progress)} %` : "(queued)"}`);
      showWaiting();
      if (Date.now() > deadline) throw new Error("still scoring after 10 minutes: open the run again later");
      await new Promise((resolve) => setTimeout(resolve, SCORING_POLL_MS));
      if (current?.info !== info) return null;
      const job = await getJson(`/jobs/${path(answer.job_id)}`);
      if (job.state === "failed") throw new Error(`scoring failed: ${job.error}`);
      answer = job.state === "succeeded" ? await ask() : { ...answer, state: job.state, progress: job.progress };
    }
    if (current?.info !== info) return null;
    state("");
    current.plot.showPredictions(answer, champion);
    return champion;
  } catch (err) {
    state("no strip");
    say(`predictions: ${err.message}`, "error");
    return null;
  }
}

function showWaiting() {
  const box = document.getElementById("label-next");
  if (box && !box.dataset.waiting) {
    box.dataset.waiting = "1";
    current.waiting = true;
    show(box, html`<h3>Label next <small>once the champion has scored this run</small></h3>`);
  }
}

function labelNext(info, champion) {
  delete document.getElementById("label-next").dataset.waiting;
  current.waiting = false;
  current.next = new LabelNext(document.getElementById("label-next"), info, champion, goToSuggestion);
  current.next.refresh();
}

// j: the next suggestion, selected, so that a accepts it and 1–5 label it otherwise.
function goToSuggestion(suggestion) {
  if (!suggestion) {
    const why = current.next ? "nothing left to suggest"
      : current.waiting ? "no suggestions until the champion has scored this run" : "no champion: no suggestions";
    return say(why, "error");
  }
  current.selection = spanOf(suggestion);
  current.selected = null;
  const pad = Math.max((suggestion.end_ns - suggestion.start_ns) / 2, 1e9);
  current.plot.goTo(suggestion.start_ns - pad, suggestion.end_ns + pad);
  drawLabels();
  say(`the champion says ${suggestion.predicted} here: a accepts, 1–5 labels it otherwise`);
}

function acceptSuggestion() {
  const suggestion = current.next?.current();
  if (!suggestion) return say("press j to go to a suggestion first", "error");
  const label = labelFor(suggestion);
  if (!label) return say(`${suggestion.predicted} is more than one label: press 1–5 for the one it is`, "error");
  return change(async () => {
    const created = await current.editor.create(spanOf(suggestion), label);
    current.selection = null;
    current.selected = created.label_id;  // selected: 1–5 relabels it, Delete removes it
  }, `accepted ${label}`);
}

function wire(plot, info) {
  plot.gd.on("plotly_selected", onSelected);
  // A plain click (no drag) selects the label under the mouse; in select mode Plotly reports
  // clicks only on data points, so read the time off the x axis directly.
  let downX = null;
  plot.gd.addEventListener("mousedown", (event) => { downX = event.clientX; });
  plot.gd.addEventListener("click", (event) => {
    if (downX !== null && Math.abs(event.clientX - downX) > 3) return;  // the end of a drag
    const ns = plot.nsAtClient(event.clientX);
    if (ns !== null) selectLabel(current.editor.at(ns)?.label_id ?? null);
  });
  dragEdges(plot, current.editor, (id, edges) => change(() => current.editor.move(id, edges),
    `moved the ${edges.start_ns !== undefined ? "start" : "end"} of ${current.editor.find(id).label}`),
    (ns) => selectLabel(current.editor.at(ns)?.label_id ?? null));
  document.getElementById("jump").onsubmit = (event) => {
    event.preventDefault();
    const seconds = parseClock(document.getElementById("jump-to").value);
    if (seconds === null) return say("jump to: write a time as m:ss, h:mm:ss or seconds", "error");
    const width = plot.end - plot.start;
    const at = info.t_start_ns + seconds * 1e9;
    plot.goTo(at - width / 2, at + width / 2);
  };
  const exporter = (format) => (event) => {
    event.preventDefault();
    download(`/runs/${info.run_id}/labels?format=${format}`, `${info.run_id}-labels.${format}`)
      .catch((err) => say(err.message, "error"));
  };
  document.getElementById("export-csv").onclick = exporter("csv");
  document.getElementById("export-json").onclick = exporter("json");
}

function drawLabels() {
  const { plot, regions, editor, selected, selection } = current;
  plot.showLabels(editor.labels, selected, selection);
  regions.show(editor.labels, selected);
}

function jumpToLabel(id) {
  const label = current.editor.find(id);
  const pad = Math.max((label.end_ns - label.start_ns) / 2, 1e9);
  selectLabel(id);
  current.plot.goTo(label.start_ns - pad, label.end_ns + pad);
}

function onSelected(event) {
  const range = event && event.range && event.range.x;
  const box = (current.plot.gd.layout.selections || []).slice(-1)[0];
  const xs = range || (box && [box.x0, box.x1]);
  if (!xs) return;
  const [a, b] = [Math.min(...xs), Math.max(...xs)];
  current.selection = { start_ns: current.plot.ns(a), end_ns: current.plot.ns(b) };
  current.selected = null;
  drawLabels();
  say(`selected ${clock(a, 3)}–${clock(b, 3)} (${(b - a).toFixed(3)} s): press 1–5 to label`);
}

function selectLabel(id) {
  current.selected = id;
  current.selection = null;
  if (id) say(`label ${current.editor.find(id).label} selected: 1–5 relabels, Delete removes, drag an edge to move`);
  drawLabels();
}

async function change(doIt, message) {
  try {
    await doIt();
    say(message);
    current.next?.refresh();
  } catch (err) { say(err.message, "error"); }
  drawLabels();
}

function labelKey(label) {
  const { editor, selected, selection } = current;
  if (selected) return change(() => editor.relabel(selected, label), `relabelled as ${label}`);
  if (!selection) return say("select a time range first", "error");
  return change(async () => { await editor.create(selection, label); current.selection = null; }, `labelled ${label}`);
}

function deleteSelected() {
  const id = current.selected;
  if (!id) return;
  current.selected = null;
  return change(() => current.editor.remove(id), "label deleted");
}

async function undo() {
  try { say((await current.editor.undo()) ? "undone" : "nothing to undo"); }
  catch (err) { say(err.message, "error"); }
  current.next?.refresh();
  drawLabels();
}

function nextUnlabelled() {
  const { plot, editor, info } = current;
  const sorted = [...editor.labels].sort((a, b) => a.start_ns - b.start_ns);
  let cursor = plot.start;
  for (const l of sorted) {
    if (l.end_ns <= cursor) continue;
    if (l.start_ns > cursor + 5e6) break;  // a gap of more than a sample
    cursor = l.end_ns;
  }
  if (cursor >= info.t_end_ns) return say("everything after this point is labelled");
  const width = plot.end - plot.start;
  plot.goTo(cursor - width * 0.1, cursor + width * 0.9);
}

document.addEventListener("keydown", (event) => {
  if (!current || !location.hash.startsWith("#/run/") || event.target.tagName === "INPUT") return;
  const { plot } = current;
  const width = plot.end - plot.start;
  if (event.key >= "1" && event.key <= "5") labelKey(LABELS[Number(event.key) - 1]);
  else if (event.key === "Delete" || event.key === "Backspace") deleteSelected();
  else if (event.key === "u" || (event.key === "z" && event.ctrlKey)) undo();
  else if (event.key === "ArrowRight") plot.goTo(plot.start + width / 4, plot.end + width / 4);
  else if (event.key === "ArrowLeft") plot.goTo(plot.start - width / 4, plot.end - width / 4);
  else if (event.key === "+" || event.key === "=") plot.goTo(plot.start + width / 4, plot.end - width / 4);
  else if (event.key === "-") plot.goTo(plot.start - width / 2, plot.end + width / 2);
  else if (event.key === "0" || event.key === "Home") plot.whole();
  else if (event.key === "n") nextUnlabelled();
  else if (event.key === "j") goToSuggestion(current.next?.next());
  else if (event.key === "a") acceptSuggestion();
  else return;
  event.preventDefault();
});
