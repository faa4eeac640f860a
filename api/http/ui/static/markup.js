// Markup is written only through the `html` template tag, which escapes every value put into
// it: robot names, topics, dataset and model names come from other users and must never
// become markup in an admin's browser. The server's Content-Security-Policy is the second wall.
// `show` is the one place that assigns innerHTML.

class Html { constructor(text) { this.text = text; } }
const ENTITIES = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };
const escape = (value) => String(value ?? "").replace(/[&<>"']/g, (c) => ENTITIES[c]);
const markup = (value) =>
  value instanceof Html ? value.text : Array.isArray(value) ? value.map(markup).join("") : escape(value);

// html`<td>${x}</td>`: the literal parts are markup, every ${value} is text (escaped), unless
// it is itself an html`` result (or an array of them).
export function html(literals, ...values) {
  return new Html(literals.reduce((out, literal, i) => out + markup(values[i - 1]) + literal));
}

export function show(element, content) {
  if (!(content instanceof Html)) throw new TypeError("show() takes html`` markup only");
  element.innerHTML = content.text;
}

// Colours through the CSSOM: the CSP forbids inline style attributes.
export function paintSwatches(root, colors) {
  root.querySelectorAll("i[data-color]").forEach((swatch) => {
    swatch.style.background = colors[swatch.dataset.color];
  });
}
