// The region list beside the plots, and moving a label's edges by dragging them on the plot.

import { html, paintSwatches, show } from "./markup.js";
import { LABEL_COLORS } from "./palette.js";
import { clock } from "./time.js";

export function renderRegions(element, labels, info, selectedId, onPick) {
  const s = (ns) => (ns - info.t_start_ns) / 1e9;
  const rows = [...labels].sort((a, b) => a.start_ns - b.start_ns).map((l) => html`
    <tr class="clickable ${l.label_id === selectedId ? "selected" : ""}" data-label="${l.label_id}">
      <td><i data-color="${l.label}"></i>${l.label}</td><td>${clock(s(l.start_ns), 2)}</td>
      <td>${clock(s(l.end_ns), 2)}</td><td>${((l.end_ns - l.start_ns) / 1e9).toFixed(2)} s</td>
      <td>${l.annotator}</td></tr>`);
  show(element, html`<h3>Regions <small>(${labels.length})</small></h3>
    ${labels.length ? html`<table><thead><tr><th>label</th><th>start</th><th>end</th><th>length</th>
      <th>annotator</th></tr></thead><tbody>${rows}</tbody></table>` : html`<p>No labels yet.</p>`}`);
  paintSwatches(element, LABEL_COLORS);
  element.querySelectorAll("tr[data-label]").forEach((tr) => { tr.onclick = () => onPick(tr.dataset.label); });
}

const GRAB_PX = 5;  // how close to an edge the mouse must be to take hold of it

// A mouse press within GRAB_PX of a label's start or end takes the edge instead of starting a
// selection: the listeners sit on the plot's container in the capture phase, so Plotly's own
// drag handlers never see that press. Releasing it calls onMoved(label_id, {start_ns|end_ns}).
export function dragEdges(plot, editor, onMoved) {
  const gd = plot.gd;
  let held = null;
  let swallowClick = false;  // the click that ends an edge drag is not a click on the label

  const edgeAt = (event) => {
    const size = gd._fullLayout?._size;
    if (!size) return null;
    const box = gd.getBoundingClientRect();
    const px = event.clientX - box.left, py = event.clientY - box.top;
    if (px < size.l || px > size.l + size.w || py < size.t || py > size.t + size.h) return null;
    for (const label of editor.labels) {
      for (const edge of ["start_ns", "end_ns"]) {
        if (Math.abs(plot.pixelOf(label[edge]) - px) <= GRAB_PX) return { label, edge };
      }
    }
    return null;
  };

  gd.addEventListener("mousemove", (event) => {
    if (!held) gd.classList.toggle("on-edge", edgeAt(event) !== null);
  });
  gd.addEventListener("mousedown", (event) => {
    const hit = edgeAt(event);
    if (!hit) return;
    event.stopPropagation();
    event.preventDefault();
    held = { ...hit, ns: hit.label[hit.edge], moved: false };
  }, true);
  window.addEventListener("mousemove", (event) => {
    if (!held) return;
    const ns = plot.nsAtClient(event.clientX);
    if (ns === null) return;
    const { label, edge } = held;
    held.ns = edge === "start_ns" ? Math.min(ns, label.end_ns - 5e6) : Math.max(ns, label.start_ns + 5e6);
    held.moved = true;
    const index = plot.drawn.findIndex((s) => s.name === label.label_id);
    if (index >= 0) Plotly.relayout(gd, { [`shapes[${index}].${edge === "start_ns" ? "x0" : "x1"}`]: plot.x(held.ns) });
  });
  window.addEventListener("mouseup", (event) => {
    if (!held) return;
    const { label, edge, ns, moved } = held;
    held = null;
    swallowClick = true;
    setTimeout(() => { swallowClick = false; }, 0);
    if (moved && ns !== label[edge]) onMoved(label.label_id, { [edge]: ns });
  }, true);
  gd.addEventListener("click", (event) => { if (swallowClick) event.stopPropagation(); }, true);
}
