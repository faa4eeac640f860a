// Uploading a log: tus 1.0.0 resumable uploads under /api/v1/uploads, in chunks, so a
// multi-GB log survives a dropped connection or a reload. The upload's URL is remembered in
// localStorage under the file's name, size and modification time (the URL is no secret: every
// request still needs the token, which stays in sessionStorage); choosing the same file again
// continues from the server's offset. A server without /uploads gets the one-request upload.

import { API, Refusal, getJson, token } from "./api.js";

const TUS = { "Tus-Resumable": "1.0.0" };
export const CHUNK_BYTES = 8 * 1024 * 1024;
const MIN_CHUNK_BYTES = 256 * 1024;
const STORE_WAIT_MS = 10 * 60 * 1000;  // hashing and storing a multi-GB log takes a while
const fileKey = (file) => `contactlab-upload:${file.name}:${file.size}:${file.lastModified}`;
const b64 = (text) => btoa(String.fromCharCode(...new TextEncoder().encode(text)));

async function tus(url, method, headers = {}, body = undefined) {
  const response = await fetch(url, { method, body, headers: { ...TUS, Authorization: `Bearer ${token()}`, ...headers } });
  if (!response.ok && response.status !== 404 && response.status !== 410) {  // 404/410: gone
    const detail = await response.json().then((b) => b.detail).catch(() => response.statusText);
    throw new Refusal(response.status, detail || `${method} ${response.status}`);
  }
  return response;
}

// Whether this server takes tus uploads, read from its OpenAPI document (asked once), so that
// an older server is never sent a request that fails and logs an error in the console.
let resumable = null;
async function serverResumes() {
  resumable ??= fetch("/openapi.json").then((r) => r.json()).then((spec) => `${API}/uploads` in spec.paths, () => false);
  return resumable;
}

// The upload's URL: the remembered one while the server still has it, else a new upload.
async function uploadUrl(file, fields) {
  if (!(await serverResumes())) return null;
  const known = localStorage.getItem(fileKey(file));
  if (known) {
    const head = await tus(known, "HEAD");
    if (head.ok) return { url: known, offset: Number(head.headers.get("Upload-Offset")) };
    localStorage.removeItem(fileKey(file));  // expired or finished and cleaned up
  }
  const meta = Object.entries({ filename: file.name, ...fields }).filter(([, v]) => v)
    .map(([k, v]) => `${k} ${b64(v)}`).join(",");
  const created = await tus(`${API}/uploads`, "POST", { "Upload-Length": String(file.size), "Upload-Metadata": meta });
  const url = new URL(created.headers.get("Location"), location.href).pathname;
  localStorage.setItem(fileKey(file), url);
  return { url, offset: 0 };
}

// Sends the file from the server's offset on; onProgress(fraction) after each chunk.
// Returns the ingest job's id.
export async function resumableUpload(file, fields, onProgress) {
  const target = await uploadUrl(file, fields);
  if (!target) return plainUpload(file, fields, onProgress);
  let { offset } = target;
  let chunk = CHUNK_BYTES;
  onProgress(file.size ? offset / file.size : 0, offset > 0);
  while (offset < file.size) {
    const body = file.slice(offset, offset + chunk);
    const response = await fetch(target.url, { method: "PATCH", body, headers: { ...TUS, Authorization: `Bearer ${token()}`,
      "Content-Type": "application/offset+octet-stream", "Upload-Offset": String(offset) } });
    if (response.status === 413 && chunk > MIN_CHUNK_BYTES) { chunk /= 2; continue; }  // a smaller body limit
    if (response.status === 409) {  // our offset is stale: ask the server where it stands
      offset = Number((await tus(target.url, "HEAD")).headers.get("Upload-Offset"));
      continue;
    }
    if (!response.ok) {
      const detail = await response.json().then((b) => b.detail).catch(() => response.statusText);
      throw new Refusal(response.status, detail);
    }
    offset = Number(response.headers.get("Upload-Offset"));
    onProgress(offset / file.size, false);
  }
  const id = target.url.split("/").pop();
  // The job is queued once the last byte is in and the log has been checked; a log that was
  // refused says why, and a server that stays silent is given up on rather than waited for ever.
  const deadline = Date.now() + STORE_WAIT_MS;
  while (Date.now() < deadline) {
    const status = await getJson(`/uploads/${id}`);
    if (status.job_id) { localStorage.removeItem(fileKey(file)); return status.job_id; }
    if (status.complete && status.error) { localStorage.removeItem(fileKey(file)); throw new Error(status.error); }
    await new Promise((r) => setTimeout(r, 300));
  }
  throw new Error(`the server has every byte but stored no log within ${STORE_WAIT_MS / 1000} s: try again later`);
}

// The one-request multipart upload (POST /runs), for a server without /uploads.
function plainUpload(file, fields, onProgress) {
  const form = new FormData();
  form.append("file", file);
  for (const [k, v] of Object.entries(fields)) if (v) form.append(k, v);
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();  // fetch has no upload progress
    xhr.open("POST", `${API}/runs`);
    xhr.setRequestHeader("Authorization", `Bearer ${token()}`);
    xhr.upload.onprogress = (e) => { if (e.lengthComputable) onProgress(e.loaded / e.total, false); };
    xhr.onerror = () => reject(new Error("the upload was interrupted"));
    xhr.onload = () => {
      const body = JSON.parse(xhr.responseText || "{}");
      if (xhr.status === 202) resolve(body.job_id);
      else reject(new Refusal(xhr.status, body.detail || xhr.statusText));
    };
    xhr.send(form);
  });
}

// Follows an ingest job to its end; returns its run ids.
export async function ingested(jobId, onProgress) {
  for (;;) {
    const job = await getJson(`/jobs/${jobId}`);
    onProgress(job.progress);
    if (job.state === "failed") throw new Error(job.error);
    if (job.state === "succeeded") return job.result.run_ids;
    await new Promise((r) => setTimeout(r, 300));
  }
}
