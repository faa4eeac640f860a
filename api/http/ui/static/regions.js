// The region list beside the plots, and moving a label's edges by dragging them on the plot.

import { html, paintSwatches, show } from "./markup.js";
import { LABEL_COLORS } from "./palette.js";
import { clock } from "./time.js";

const ROW_PX = 22;  // every row is this tall, so only the rows in sight need drawing

// An hour holds thousands of labels: the list draws only the rows scrolled into sight (a
// spacer as tall as all of them keeps the scroll bar true), so it costs the same at any length.
export class RegionList {
  constructor(element, info, onPick) {
    this.info = info;
    this.labels = [];
    this.selectedId = null;
    show(element, html`<h3>Regions <small id="region-count"></small></h3>
      <div class="region region-head"><span>label</span><span>start</span><span>end</span><span>length</span>
        <span>annotator</span></div>
      <div class="region-scroll"><div class="region-spacer"><div class="region-rows"></div></div></div>`);
    this.count = element.querySelector("#region-count");
    this.scroller = element.querySelector(".region-scroll");
    this.spacer = element.querySelector(".region-spacer");
    this.rows = element.querySelector(".region-rows");
    this.scroller.addEventListener("scroll", () => this.draw());
    this.rows.addEventListener("click", (event) => {
      const row = event.target.closest("[data-label]");
      if (row) onPick(row.dataset.label);
    });
  }

  show(labels, selectedId) {
    const newlySelected = selectedId && selectedId !== this.selectedId;
    this.labels = [...labels].sort((a, b) => a.start_ns - b.start_ns);
    this.selectedId = selectedId;
    this.count.textContent = `(${labels.length})`;
    this.spacer.style.height = `${this.labels.length * ROW_PX}px`;
    const row = this.labels.findIndex((l) => l.label_id === selectedId) * ROW_PX;
    const { scrollTop, clientHeight } = this.scroller;
    if (newlySelected && (row < scrollTop || row + ROW_PX > scrollTop + clientHeight)) {
      this.scroller.scrollTop = row - clientHeight / 3;  // a label picked on the plot comes into sight
    }
    this.draw();
  }

  draw() {
    const s = (ns) => (ns - this.info.t_start_ns) / 1e9;
    const first = Math.max(0, Math.floor(this.scroller.scrollTop / ROW_PX) - 5);
    const shown = this.labels.slice(first, first + Math.ceil(this.scroller.clientHeight / ROW_PX) + 10);
    this.rows.style.top = `${first * ROW_PX}px`;
    show(this.rows, html`${shown.map((l) => html`
      <div class="region clickable ${l.label_id === this.selectedId ? "selected" : ""}" data-label="${l.label_id}">
        <span><i data-color="${l.label}"></i>${l.label}</span><span>${clock(s(l.start_ns), 2)}</span>
        <span>${clock(s(l.end_ns), 2)}</span><span>${((l.end_ns - l.start_ns) / 1e9).toFixed(2)} s</span>
        <span>${l.annotator}</span></div>`)}`);
    paintSwatches(this.rows, LABEL_COLORS);
  }
}

const GRAB_PX = 5;  // how close to an edge the mouse must be to take hold of it

// A mouse press within GRAB_PX of a label's start or end takes the edge instead of starting a
// selection: the listeners sit on the plot's container in the capture phase, so Plotly's own
// drag handlers never see that press. Releasing it calls onMoved(label_id, {start_ns|end_ns});
// releasing it where it was pressed is a click there (onClick(ns)), so a label a few pixels
// wide can still be selected.
export function dragEdges(plot, editor, onMoved, onClick) {
  const gd = plot.gd;
  let held = null;
  let swallowClick = false;  // the click that ends an edge drag is not a click on the label

  const edgeAt = (event) => {
    const size = gd._fullLayout?._size;
    if (!size) return null;
    const box = gd.getBoundingClientRect();
    const px = event.clientX - box.left, py = event.clientY - box.top;
    if (px < size.l || px > size.l + size.w || py < size.t || py > size.t + size.h) return null;
    // Where two labels meet, the edge belongs to the one the mouse is inside.
    const ns = plot.nsAtClient(event.clientX);
    let found = null;
    for (const label of editor.labels) {
      for (const edge of ["start_ns", "end_ns"]) {
        if (Math.abs(plot.pixelOf(label[edge]) - px) > GRAB_PX) continue;
        if (label.start_ns <= ns && ns < label.end_ns) return { label, edge };
        found ??= { label, edge };
      }
    }
    return found;
  };

  gd.addEventListener("mousemove", (event) => {
    if (!held) gd.classList.toggle("on-edge", edgeAt(event) !== null);
  });
  gd.addEventListener("mousedown", (event) => {
    const hit = edgeAt(event);
    if (!hit) return;
    event.stopPropagation();
    event.preventDefault();
    held = { ...hit, ns: hit.label[hit.edge], moved: false, downX: event.clientX };
  }, true);
  window.addEventListener("mousemove", (event) => {
    if (!held || (!held.moved && Math.abs(event.clientX - held.downX) < 2)) return;
    const ns = plot.nsAtClient(event.clientX);
    if (ns === null) return;
    const { label, edge } = held;
    held.ns = edge === "start_ns" ? Math.min(ns, label.end_ns - 5e6) : Math.max(ns, label.start_ns + 5e6);
    held.moved = true;
    plot.ghost = { start_ns: label.start_ns, end_ns: label.end_ns, [edge]: held.ns };
    plot.redrawShapes();
  });
  window.addEventListener("mouseup", (event) => {
    if (!held) return;
    const { label, edge, ns, moved } = held;
    held = null;
    plot.ghost = null;
    plot.redrawShapes();
    swallowClick = true;
    setTimeout(() => { swallowClick = false; }, 0);
    if (!moved) onClick(plot.nsAtClient(event.clientX));
    else if (ns !== label[edge]) onMoved(label.label_id, { [edge]: ns });
  }, true);
  gd.addEventListener("click", (event) => { if (swallowClick) event.stopPropagation(); }, true);
}
