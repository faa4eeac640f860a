// The models page: per model, each registered version's recipe (the training run's
// parameters), its scores and its confusion matrix as a table; then the champions' plots.

import { api, getJson, path } from "./api.js";
import { html, show } from "./markup.js";

// The recipe fields worth a glance; the rest (lr, batch size, threads, …) stay in MLflow.
const RECIPE = ["arch", "loss", "target", "head", "epochs", "seed"];

const recipe = (v) => html`<dl class="recipe">
    ${RECIPE.filter((k) => k in v.recipe).map((k) => html`<dt>${k}</dt><dd>${v.recipe[k]}</dd>`)}
    <dt>dataset</dt><dd>${v.tags.dataset}@${v.tags.dataset_version}</dd></dl>`;

// Rows are the true class, columns the predicted one, both named by the version's classes.
const confusion = ({ classes, confusion_matrix: matrix }) => html`<table class="confusion">
    <thead><tr><th>true \\ predicted</th>${classes.map((c) => html`<th scope="col">${c}</th>`)}</tr></thead>
    <tbody>${matrix.map((row, i) => html`<tr><th scope="row">${classes[i]}</th>
      ${row.map((n) => html`<td>${n}</td>`)}</tr>`)}</tbody></table>`;

const versionRow = (v) => html`<tr data-version="${v.version}"><td>${v.version}</td>
    <td>${v.champion ? "★ champion" : ""}</td><td>${recipe(v)}</td>
    <td>${v.metrics.accuracy.toFixed(4)}</td><td>${v.metrics.contact_accuracy.toFixed(4)}</td>
    <td>${confusion(v.metrics)}</td></tr>`;

async function image(route) {
  const blob = await (await api(route)).blob();  // images need the token too
  return URL.createObjectURL(blob);
}

export async function renderModels(view) {
  const names = await getJson("/models");
  const tables = [];
  const pictures = [];
  for (const name of names) {
    const versions = await getJson(`/models/${path(name)}/versions`);
    pictures.push(...versions.filter((v) => v.champion).map((v) => [name, v.version]));
    tables.push(html`<h3>${name}</h3><table class="models" data-model="${name}"><thead><tr>
      <th>version</th><th>champion</th><th>recipe</th><th>accuracy</th><th>contact accuracy</th>
      <th>confusion (rows: true, columns: predicted)</th></tr></thead>
      <tbody>${versions.map(versionRow)}</tbody></table>`);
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
