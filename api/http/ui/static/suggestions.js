// The "label next" list: this run's unlabelled stretches the champion is least sure of
// (GET /runs/{id}/suggestions), in the server's order: the predicted classes in turn, each
// least sure first. j jumps to the next one and selects it; a accepts
// the champion's class as the label, a normal label POST that 1–5, u and Delete then correct.

import { getJson, path, say } from "./api.js";
import { html, paintSwatches, show } from "./markup.js";
import { CLASS_COLORS, LABELS } from "./palette.js";
import { clock } from "./time.js";

const SHOWN = 10;

export class LabelNext {
  constructor(element, info, champion, onPick) {
    this.element = element;
    this.info = info;
    this.champion = champion;
    this.items = [];
    this.at = -1;  // the suggestion last jumped to
    element.addEventListener("click", (event) => {
      const row = event.target.closest("[data-at]");
      if (row) onPick(this.pick(Number(row.dataset.at)));
    });
  }

  // Again after every label change: a new label takes its stretch off the list.
  async refresh() {
    const query = `model=${path(this.champion.name)}&limit=${SHOWN}`;
    try {
      this.items = await getJson(`/runs/${path(this.info.run_id)}/suggestions?${query}`);
    } catch (err) {
      this.items = [];
      say(`label next: ${err.message}`, "error");
    }
    this.at = -1;
    this.draw();
  }

  next() { return this.items.length ? this.pick((this.at + 1) % this.items.length) : null; }
  current() { return this.items[this.at] || null; }
  pick(at) { this.at = at; this.draw(); return this.items[at]; }

  draw() {
    const s = (ns) => (ns - this.info.t_start_ns) / 1e9;
    const rows = this.items.map((item, i) => html`
      <li class="clickable ${i === this.at ? "selected" : ""}" data-at="${i}">
        <i data-color="${item.predicted}"></i>${item.predicted}
        ${clock(s(item.start_ns), 2)}–${clock(s(item.end_ns), 2)}
        <small>unsure ${item.score.toFixed(2)}</small></li>`);
    show(this.element, html`<h3>Label next <small>${this.champion.name} v${this.champion.version}:
      j jumps to the next, a accepts its class</small></h3>
      ${this.items.length ? html`<ol>${rows}</ol>` : html`<p>Nothing left to suggest.</p>`}`);
    paintSwatches(this.element, CLASS_COLORS);
  }
}

// The label a suggestion's class stands for: itself where the champion's classes are labels
// (a 5-class model, or non_contact); null where one class is several labels.
export const labelFor = (suggestion) => (LABELS.includes(suggestion.predicted) ? suggestion.predicted : null);

// A selection over exactly the suggestion's stretch (its exact times go back in the POST).
export function spanOf(suggestion) {
  const { start_ns, end_ns, start_ns_exact, end_ns_exact } = suggestion;
  return { start_ns, end_ns, start_ns_exact, end_ns_exact };
}
