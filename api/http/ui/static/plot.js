// The run's plot: four stacked, time-aligned signal plots and the model's strip on top.
//
// Every change of the visible range — keys, the jump field, the region list, the toolbar,
// "reset axes", the wheel, a drag in pan mode — ends in `request`, which asks the server for
// the detail of that range. A fetch still under way when a newer one starts is aborted, so a
// late answer never replaces a newer view.

import { getJson, say } from "./api.js";
import { LABEL_COLORS, LABEL_OPACITY, classColor } from "./palette.js";
import { clockTicks } from "./time.js";

const GROUPS = ["tau_J", "tau_ext", "e", "e_dot"];
const GROUP_TITLES = ["τ_J (Nm)", "τ_ext (Nm)", "e = q_d − q (rad)", "ė (rad/s)"];
const STRIP = [0.965, 1];  // the prediction strip's share of the height, inside the plot area
const PLOTS_TOP = 0.945;    // the signal plots (and label regions) end here, below the strip
const SETTLE_MS = 0;        // relayouts of one task (Plotly sends several at once) make one fetch
const MIN_SPAN_NS = 50e6;   // 10 samples at 200 Hz: zooming stops here
const MARGIN = { t: 34, l: 70, r: 12, b: 40 };

export class RunPlot {
  constructor(element, info, config = {}) {
    this.gd = element;
    this.info = info;
    this.start = info.t_start_ns;
    this.end = info.t_end_ns;
    this.signals = null;
    this.strip = null;       // the heatmap trace of the model's segments, once they arrive
    this.labels = [];        // label regions, the selected label and the selection:
    this.selectedId = null;  // drawn as shapes (see shapes())
    this.selection = null;
    this.ghost = null;       // where an edge being dragged would put the label
    this.controller = null;  // the fetch under way, to abort when a newer range is asked for
    this.timer = null;
    this.config = config;
  }

  x(ns) { return (ns - this.info.t_start_ns) / 1e9; }  // seconds since the run's start
  ns(x) { return Math.round(this.info.t_start_ns + x * 1e9); }

  async open() {
    await this.fetch();
    this.gd.on("plotly_relayout", (change) => this.onRelayout(change));
  }

  // Keys, the jump field and the region list move the view here; the wheel, the toolbar and
  // Plotly's own drags arrive through onRelayout. Both end in request(): the detail of the new
  // range is fetched and drawn in one redraw (code moves skip Plotly's redraw of the old data).
  goTo(startNs, endNs) {
    const t0 = this.info.t_start_ns, t1 = this.info.t_end_ns;
    const width = Math.min(Math.max(endNs - startNs, MIN_SPAN_NS), t1 - t0);
    let start = Math.max(t0, startNs);
    if (start + width > t1) start = t1 - width;
    this.request(Math.round(start), Math.round(start + width), 0);
  }

  whole() { this.goTo(this.info.t_start_ns, this.info.t_end_ns); }

  onRelayout(change) {
    const keys = Object.keys(change);
    if (keys.some((k) => k.startsWith("xaxis.autorange"))) return this.whole();  // double click
    if (!keys.some((k) => k.startsWith("xaxis.range"))) return;  // shapes, selections, modes
    const [a, b] = this.gd.layout.xaxis.range;
    this.request(this.ns(a), this.ns(b), SETTLE_MS);
  }

  // The one path to new detail: remember the range asked for, and fetch it once input settles.
  request(startNs, endNs, settleMs) {
    this.start = startNs;
    this.end = endNs;
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.fetch(), settleMs);
  }

  async fetch() {
    this.controller?.abort();
    const controller = (this.controller = new AbortController());
    // About one point per pixel column (a bucket's minimum and maximum per two columns).
    const width = this.gd._fullLayout?._size?.w ?? this.gd.clientWidth - MARGIN.l - MARGIN.r;
    const query = `start_ns=${this.start}&end_ns=${this.end}&max_points=${Math.max(400, Math.round(width))}`;
    try {
      const signals = await getJson(`/runs/${this.info.run_id}/signals?${query}`, { signal: controller.signal });
      if (controller !== this.controller) return;  // a newer range was asked for meanwhile
      this.signals = signals;
      await this.render();
    } catch (err) {
      if (err.name !== "AbortError") say(err.message, "error");
    }
  }

  render() {
    const x = this.signals.t_ns.map((ns) => this.x(ns));
    const traces = [];
    GROUPS.forEach((group, g) => {
      for (let j = 1; j <= 7; j++) {
        traces.push({ x, y: this.signals.channels[`${group}_${j}`], type: "scatter", mode: "lines",
          name: `joint ${j}`, legendgroup: `joint${j}`, showlegend: g === 0, hoverinfo: "x+y+name",
          xaxis: "x", yaxis: g === 0 ? "y" : `y${g + 1}`, line: { width: 1 } });
      }
    });
    // Always a strip trace, empty until the model's answer comes: adding a trace later would
    // make Plotly draw the whole figure again instead of only the strip.
    traces.push(this.strip || { type: "heatmap", name: "model", x: [], y: [], z: [[]], xaxis: "x", yaxis: "y5",
      showscale: false, hoverinfo: "skip" });
    return Plotly.react(this.gd, traces, this.layout(), this.plotConfig());
  }

  layout() {
    const range = [this.x(this.start), this.x(this.end)];
    const layout = {
      uirevision: this.info.run_id,  // keeps joints hidden from the legend across redraws
      margin: MARGIN, dragmode: "select", selectdirection: "h",
      plot_bgcolor: "#ffffff", paper_bgcolor: "#ffffff", hovermode: "closest",
      legend: { orientation: "h", y: -0.06, groupclick: "togglegroup" },
      xaxis: { range, anchor: "y4", gridcolor: "#e6e6e6", zeroline: false,
        title: { text: "time since the run's start (m:ss)" }, ...clockTicks(...range) },
      yaxis5: { domain: STRIP, fixedrange: true, showticklabels: false, showgrid: false, zeroline: false,
        ticks: "", title: { text: this.strip ? "model" : "", font: { size: 11 } } },
      shapes: this.shapes(),
    };
    GROUPS.forEach((_, g) => {
      const top = PLOTS_TOP - g * (PLOTS_TOP / 4);
      layout[g === 0 ? "yaxis" : `yaxis${g + 1}`] = { title: { text: GROUP_TITLES[g] }, fixedrange: true,
        domain: [top - PLOTS_TOP / 4 + 0.02, top], gridcolor: "#e6e6e6", zerolinecolor: "#cccccc" };
    });
    return layout;
  }

  plotConfig() {
    // Plotly's own "reset axes" returns to the range of the first draw; ours always shows the
    // whole run, through the same goTo as everything else.
    const reset = { name: "Reset axes (whole run)", icon: Plotly.Icons.home, click: () => this.whole() };
    return { scrollZoom: true, displaylogo: false, responsive: true, displayModeBar: true,
      modeBarButtonsToRemove: ["resetScale2d", "autoScale2d", "lasso2d", "toImage"],
      modeBarButtonsToAdd: [reset], ...this.config };
  }

  // The model's answer, as segments (or, from an older server, one row per window).
  showPredictions(response, champion) {
    const { classes, segments } = asSegments(response, champion);
    this.strip = segments.length ? this.stripTrace(classes, segments) : null;
    if (this.signals) this.render();
  }

  stripTrace(classes, segments) {
    const edges = [], z = [], text = [];
    for (const s of segments) {
      const last = edges[edges.length - 1];
      const a = last === undefined ? this.x(s.t_start_ns) : Math.max(last, this.x(s.t_start_ns));
      const b = this.x(s.t_end_ns);
      if (b <= a) continue;
      if (last === undefined) edges.push(a);
      else if (a > last) { edges.push(a); z.push(null); text.push(""); }  // a gap: no window
      edges.push(b);
      z.push(classes.indexOf(s.predicted));
      text.push(`${s.predicted}, confidence ${(100 * s.confidence).toFixed(0)} %`);
    }
    const n = classes.length;
    const colorscale = classes.flatMap((c, i) => [[i / n, classColor(c)], [(i + 1) / n, classColor(c)]]);
    return { type: "heatmap", name: "model", x: edges, y: [0, 1], z: [z], text: [text],
      xaxis: "x", yaxis: "y5", zmin: -0.5, zmax: n - 0.5, colorscale, showscale: false,
      hoverongaps: false, hovertemplate: "%{text}<extra></extra>" };
  }

  // Label regions span all four plots; the selection is drawn over all four as well.
  showLabels(labels, selectedId, selection) {
    Object.assign(this, { labels, selectedId, selection });
    this.redrawShapes();
  }

  redrawShapes() {
    if (this.signals) Plotly.relayout(this.gd, { shapes: this.shapes() });
  }

  // One path shape per label name holds all its regions near the view (within a view's width,
  // so a pan shows its neighbours at once): Plotly redraws every shape on every zoom, and an
  // hour holds thousands of labels, so a shape per label would cost seconds per redraw.
  shapes() {
    const width = this.x(this.end) - this.x(this.start);
    const a = this.x(this.start) - width, b = this.x(this.end) + width;
    const regions = {};
    for (const l of this.labels) {
      const x0 = this.x(l.start_ns), x1 = this.x(l.end_ns);
      if (x1 >= a && x0 <= b) (regions[l.label] ||= []).push(`M${x0},0H${x1}V${PLOTS_TOP}H${x0}Z`);
    }
    const shapes = Object.entries(regions).map(([label, parts]) => ({
      type: "path", path: parts.join(""), xref: "x", yref: "paper", name: label, layer: "below",
      fillcolor: LABEL_COLORS[label], opacity: LABEL_OPACITY[label] || 0.25, line: { width: 0 },
    }));
    const chosen = this.labels.find((l) => l.label_id === this.selectedId);
    const outline = (x0, x1, name, line) => ({ type: "rect", xref: "x", yref: "paper", name, layer: "above",
      x0, x1, y0: 0, y1: PLOTS_TOP, fillcolor: "rgba(0,0,0,0.06)", line: { color: "#000000", ...line } });
    if (chosen) shapes.push(outline(this.x(chosen.start_ns), this.x(chosen.end_ns), chosen.label_id, { width: 2 }));
    if (this.selection) {
      shapes.push(outline(this.x(this.selection.start_ns), this.x(this.selection.end_ns), "selection",
        { width: 1.5, dash: "dash" }));
    }
    if (this.ghost) {
      shapes.push(outline(this.x(this.ghost.start_ns), this.x(this.ghost.end_ns), "moving", { width: 2, dash: "dot" }));
    }
    return shapes;
  }

  // The pixel column of a time on the x axis, and the time under a pixel column.
  pixelOf(ns) { const xa = this.gd._fullLayout.xaxis; return xa._offset + xa.d2p(this.x(ns)); }
  nsAtClient(clientX) {
    const xa = this.gd._fullLayout.xaxis;
    const px = clientX - this.gd.getBoundingClientRect().left - xa._offset;
    return px >= 0 && px <= xa._length ? this.ns(xa.p2d(px)) : null;
  }
}

// Today's server answers {model, version, classes, segments}; an older one a list of windows.
// Consecutive windows with the same class become one segment (mean confidence).
export function asSegments(response, champion) {
  if (!Array.isArray(response)) return response;
  const segments = [];
  for (const w of response) {
    const last = segments[segments.length - 1];
    if (last && last.predicted === w.predicted && w.t_start_ns <= last.t_end_ns) {
      last.t_end_ns = w.t_end_ns;
      last.sum += w.probability;
      last.n += 1;
    } else {
      segments.push({ t_start_ns: w.t_start_ns, t_end_ns: w.t_end_ns, predicted: w.predicted, sum: w.probability, n: 1 });
    }
  }
  const classes = [...new Set(["non_contact", "intentional", "collision", ...segments.map((s) => s.predicted)])];
  return { model: champion.name, version: champion.version, classes,
    segments: segments.map(({ sum, n, ...s }) => ({ ...s, confidence: sum / n })) };
}
