// Access to the API under /api/v1, with this tab's token, and the status line.
//
// The token lives in this tab's sessionStorage: gone when the tab closes, and not shared
// with other tabs (localStorage would keep it on disk for any script on the origin to find).

export const API = "/api/v1";
const TOKEN_KEY = "contactlab-token";
export const token = () => sessionStorage.getItem(TOKEN_KEY);
export const setToken = (value) => sessionStorage.setItem(TOKEN_KEY, value);
export const path = encodeURIComponent;  // for names put into API paths

// An API refusal: the one-line reason, and the body's detail as the server sent it.
export class Refusal extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : detail?.message || JSON.stringify(detail));
    this.status = status;
    this.detail = detail;
  }
}

export async function api(route, options = {}) {
  const headers = { Authorization: `Bearer ${token()}`, ...(options.headers || {}) };
  if (options.json !== undefined) {
    headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(options.json);
  }
  const response = await fetch(route.startsWith("/api/") ? route : API + route, { ...options, headers });
  if (response.status === 401) { logout(); throw new Error("please log in"); }
  if (!response.ok) {
    const body = await response.json().catch(() => ({}));
    throw new Refusal(response.status, body.detail || response.statusText);
  }
  return response;
}
export const getJson = async (route, options) => JSON.parse(await (await api(route, options)).text(), keepExact);

// Times in nanoseconds (1.7e18) are beyond a JS number's 2^53: parsing rounds them to 256 ns.
// Each *_ns value keeps its exact digits beside it as *_ns_exact, and `exact` sends those back
// unchanged (an undo must restore the very value it replaced).
function keepExact(key, value, context) {
  if (key.endsWith("_ns") && context?.source && !Number.isSafeInteger(value)) this[`${key}_exact`] = context.source;
  return value;
}
export const exact = (item, key) => (item[`${key}_exact`] && JSON.rawJSON ? JSON.rawJSON(item[`${key}_exact`]) : item[key]);

// Downloads need the bearer header too, so they go through fetch and a blob, not a plain link.
export async function download(route, filename) {
  const blob = await (await api(route)).blob();
  const link = document.createElement("a");
  link.href = URL.createObjectURL(blob);
  link.download = filename;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(link.href), 10_000);
}

export function say(text, kind = "ok") {
  const box = document.getElementById("message");
  box.textContent = text;
  box.className = text ? kind : "";
}

export function logout() {
  sessionStorage.removeItem(TOKEN_KEY);
  location.hash = "#/login";
}
