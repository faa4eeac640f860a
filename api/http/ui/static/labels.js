// A run's label intervals: create, relabel, move an edge, delete, undo. Every change goes
// through the API (POST, PATCH, DELETE), so each is a revision in the label's history.

import { api, exact, getJson } from "./api.js";

export class LabelEditor {
  constructor(info) {
    this.info = info;
    this.base = `/runs/${info.run_id}/labels`;
    this.labels = [];
    this.undoSteps = [];
  }

  async refresh() { this.labels = await getJson(this.base); }
  find(id) { return this.labels.find((l) => l.label_id === id); }
  at(ns) { return this.labels.find((l) => l.start_ns <= ns && ns < l.end_ns); }

  // Runs a change, keeps how to take it back, and reloads the labels; a refusal is thrown
  // with its times rewritten as seconds from the run's start.
  async act(doIt, undoIt) {
    try { await doIt(); } catch (err) { throw new Error(refusalText(err, this.info)); }
    this.undoSteps.push(undoIt);
    await this.refresh();
  }

  async create(span, label) {
    let created = null;
    const body = { start_ns: exact(span, "start_ns"), end_ns: exact(span, "end_ns"), label };
    await this.act(async () => { created = await (await api(this.base, { method: "POST", json: body })).json(); },
      () => api(`${this.base}/${created.label_id}`, { method: "DELETE" }));
    return created;
  }

  relabel(id, label) {
    const old = this.find(id);
    return this.patch(id, { label }, { label: old.label });
  }

  move(id, edges) {
    const old = this.find(id);
    return this.patch(id, edges, { start_ns: exact(old, "start_ns"), end_ns: exact(old, "end_ns") });
  }

  patch(id, change, back) {
    const url = `${this.base}/${id}`;
    return this.act(() => api(url, { method: "PATCH", json: change }), () => api(url, { method: "PATCH", json: back }));
  }

  remove(id) {
    const old = this.find(id);
    const body = { start_ns: exact(old, "start_ns"), end_ns: exact(old, "end_ns"), label: old.label };
    return this.act(() => api(`${this.base}/${id}`, { method: "DELETE" }),
      () => api(this.base, { method: "POST", json: body }));
  }

  async undo() {
    const step = this.undoSteps.pop();
    if (!step) return false;
    try { await step(); } catch (err) { throw new Error(refusalText(err, this.info)); }
    await this.refresh();
    return true;
  }
}

// The server names times in nanoseconds of the log's clock and labels by id, e.g.
// "[1700086466765717500, 1700086478993533400) overlaps label 150c1d47ab5648f1 non_contact [...]".
// Shown: seconds from the run's start and the other label's name. Where the refusal carries
// the conflicting label's fields (detail.conflict), they are used as they are.
export function refusalText(err, info) {
  const detail = err.detail;
  const seconds = (ns) => `${((Number(ns) - info.t_start_ns) / 1e9).toFixed(3)} s`;
  const conflict = detail && typeof detail === "object" ? detail.conflict : null;
  let text = typeof detail === "object" && detail ? detail.message || detail.reason || err.message : err.message;
  text = text.replace(/\blabel [0-9a-f]{8,} (\w+)/g, "label $1").replace(/-?\d{15,}/g, seconds);
  if (conflict && conflict.label && !text.includes(conflict.label)) {
    text += ` (label ${conflict.label}, ${seconds(conflict.start_ns)} to ${seconds(conflict.end_ns)})`;
  }
  return text;
}
