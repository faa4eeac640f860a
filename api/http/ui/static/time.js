// Times on screen are offsets from the run's start, written m:ss (h:mm:ss past an hour).

export function clock(seconds, decimals = 0) {
  const sign = seconds < 0 ? "−" : "";
  let rest = Math.abs(seconds);
  const hours = Math.floor(rest / 3600);
  rest -= hours * 3600;
  const minutes = Math.floor(rest / 60);
  rest -= minutes * 60;
  let secs = rest.toFixed(decimals);
  if (Number(secs) >= 60) secs = (59.999).toFixed(decimals);  // rounding must not show 1:60
  secs = secs.padStart(decimals ? decimals + 3 : 2, "0");
  return hours ? `${sign}${hours}:${String(minutes).padStart(2, "0")}:${secs}` : `${sign}${minutes}:${secs}`;
}

// "1:23.5", "1:02:03", "83.5" or "83.5 s" → seconds; null when it is none of them.
export function parseClock(text) {
  const parts = text.trim().replace(/\s*s$/, "").split(":");
  if (parts.length > 3 || parts.some((p) => !/^\d+(\.\d*)?$/.test(p))) return null;
  return parts.reduce((total, part) => total * 60 + Number(part), 0);
}

// Tick positions and their m:ss texts for a view of a..b seconds, about eight of them.
const STEPS = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200];
export function clockTicks(a, b) {
  const step = STEPS.find((s) => (b - a) / s <= 8) || STEPS[STEPS.length - 1];
  const decimals = step < 0.1 ? 2 : step < 1 ? 1 : 0;
  const values = [];
  for (let v = Math.ceil(a / step) * step; v <= b; v += step) values.push(Number(v.toFixed(6)));
  return { tickmode: "array", tickvals: values, ticktext: values.map((v) => clock(v, decimals)) };
}
