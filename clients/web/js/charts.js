// Small accessible SVG charts (no libraries): every chart is role="img" with a <title> and a
// <desc> that states the numbers, so a screen reader gets the data, not just "image".

const NS = "http://www.w3.org/2000/svg";
let uid = 0;

/** Series colours: dark enough for ≥ 3:1 against white (WCAG non-text contrast). */
export const PALETTE = ["#1f5fa8", "#a34700", "#2b6e2f", "#6a3d9a", "#8a1c4a", "#00666b"];
export const RESULTANT_COLOR = "#333333";

function el(name, attrs = {}, text) {
  const node = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) {
    if (v !== undefined && v !== null) node.setAttribute(k, String(v));
  }
  if (text !== undefined) node.textContent = text;
  return node;
}

function fmt(v, digits = 1) {
  return v === null || v === undefined || !Number.isFinite(v) ? "–" : v.toFixed(digits);
}

function niceMax(v) {
  if (!(v > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(v));
  for (const m of [1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10]) if (m * p >= v) return m * p;
  return 10 * p;
}

function frame(title, desc, width, height) {
  const id = `chart${++uid}`;
  const svg = el("svg", {
    xmlns: NS, viewBox: `0 0 ${width} ${height}`, width, height, role: "img",
    "aria-labelledby": `${id}-t ${id}-d`, class: "chart",
  });
  svg.append(el("title", { id: `${id}-t` }, title), el("desc", { id: `${id}-d` }, desc));
  svg.append(el("rect", { x: 0, y: 0, width, height, fill: "#ffffff" }));
  svg.append(el("text", { x: 8, y: 18, class: "chart-title", fill: "#1a1a1a" }, title));
  return svg;
}

function tickCount(yMax) {
  for (const n of [5, 4, 6, 3]) {
    const step = yMax / n;
    if (Math.abs(step * 10 - Math.round(step * 10)) < 1e-9 && (yMax < 5 || Number.isInteger(Math.round(step * 1e9) / 1e9))) return n;
  }
  return 4;
}

function yAxis(svg, box, yMax, label, yMin = 0) {
  const { x0, y0, w, h } = box;
  const ticks = tickCount(yMax - yMin);
  for (let i = 0; i <= ticks; i++) {
    const v = yMin + ((yMax - yMin) * i) / ticks;
    const y = y0 + h - (h * i) / ticks;
    svg.append(el("line", { x1: x0, x2: x0 + w, y1: y, y2: y, stroke: i ? "#d0d4d9" : "#4a4f55" }));
    svg.append(el("text", { x: x0 - 6, y: y + 4, "text-anchor": "end", class: "chart-tick", fill: "#1a1a1a" },
      fmt(v, Number.isInteger(Math.round(v * 1e9) / 1e9) ? 0 : 1)));
  }
  svg.append(el("text", {
    x: 14, y: y0 + h / 2, transform: `rotate(-90 14 ${y0 + h / 2})`, "text-anchor": "middle",
    class: "chart-axis", fill: "#1a1a1a",
  }, label));
}

function legend(svg, names, colors, x, y) {
  let cx = x;
  names.forEach((name, i) => {
    svg.append(el("rect", { x: cx, y: y - 10, width: 12, height: 12, fill: colors[i] }));
    const t = el("text", { x: cx + 16, y, class: "chart-tick", fill: "#1a1a1a" }, name);
    svg.append(t);
    cx += 24 + name.length * 7;
  });
}

/**
 * Grouped bars. groups: [{label, values: [number|null, …]}] with one value per series;
 * series: names; ref: optional {value, label} drawn as a dashed horizontal line (e.g. R).
 */
export function groupedBars({ title, yLabel, groups, series, colors = PALETTE, ref = null,
  width = 520, height = 280, digits = 1, note = "", yMax: fixedMax = null }) {
  const flat = groups.flatMap((g) => g.values).filter((v) => Number.isFinite(v));
  const yMax = fixedMax ?? niceMax(Math.max(ref ? ref.value * 1.15 : 0, ...flat, 0) * 1.05);
  const descParts = groups.map((g) => `${g.label}: ` + series.map((s, i) => `${s} ${fmt(g.values[i], digits)}`).join(", "));
  if (ref) descParts.push(`${ref.label}: ${fmt(ref.value, digits)}`);
  if (note) descParts.push(note);
  const svg = frame(title, descParts.join("; ") + ".", width, height);
  const box = { x0: 56, y0: 34, w: width - 72, h: height - 34 - 58 };
  yAxis(svg, box, yMax, yLabel);
  const gw = box.w / Math.max(groups.length, 1);
  const bw = Math.min(34, (gw * 0.8) / Math.max(series.length, 1));
  groups.forEach((g, gi) => {
    const gx = box.x0 + gi * gw + (gw - bw * series.length) / 2;
    g.values.forEach((v, si) => {
      if (!Number.isFinite(v)) return;
      const bh = (box.h * v) / yMax;
      const bar = el("rect", {
        x: gx + si * bw + 1, y: box.y0 + box.h - bh, width: bw - 2, height: Math.max(bh, 0.5),
        fill: colors[si % colors.length], class: "bar",
      });
      bar.append(el("title", {}, `${g.label}, ${series[si]}: ${fmt(v, digits)}`));
      svg.append(bar);
    });
    svg.append(el("text", {
      x: box.x0 + gi * gw + gw / 2, y: box.y0 + box.h + 16, "text-anchor": "middle",
      class: "chart-tick", fill: "#1a1a1a",
    }, g.label));
  });
  if (ref) {
    const y = box.y0 + box.h - (box.h * ref.value) / yMax;
    svg.append(el("line", { x1: box.x0, x2: box.x0 + box.w, y1: y, y2: y, stroke: "#b00020",
      "stroke-width": 2, "stroke-dasharray": "6 4", class: "ref-line" }));
    svg.append(el("text", { x: box.x0 + box.w - 4, y: y - 5, "text-anchor": "end", class: "chart-tick",
      fill: "#8a0018" }, `${ref.label} = ${fmt(ref.value, digits)}`));
  }
  if (series.length > 1) legend(svg, series, colors, box.x0, height - 12);
  else if (note) svg.append(el("text", { x: box.x0, y: height - 12, class: "chart-tick", fill: "#1a1a1a" }, note));
  return svg;
}

/**
 * Line with markers: points [{x, y, label}], e.g. score over a patient's trials. Values ≥ 0 by
 * default (the axis from 0 up); ``negative: true`` for values ≤ 0 such as SPARC (axis up to 0).
 */
export function lineChart({ title, xLabel, yLabel, points, yMax = null, width = 520, height = 220, digits = 0, negative = false }) {
  const ys = points.map((p) => p.y).filter((v) => Number.isFinite(v));
  const bottom = negative ? -niceMax(Math.max(...ys.map((v) => -v), 1)) : 0;
  const top = negative ? 0 : yMax ?? niceMax(Math.max(...ys, 1));
  const desc = points.length
    ? points.map((p) => `${p.label}: ${fmt(p.y, digits)}`).join("; ") + "."
    : "No trials yet.";
  const svg = frame(title, desc, width, height);
  const box = { x0: 56, y0: 34, w: width - 76, h: height - 34 - 40 };
  yAxis(svg, box, top, yLabel, bottom);
  svg.append(el("text", { x: box.x0 + box.w / 2, y: height - 6, "text-anchor": "middle", class: "chart-axis", fill: "#1a1a1a" }, xLabel));
  const n = points.length;
  const px = (i) => box.x0 + (n <= 1 ? box.w / 2 : (box.w * i) / (n - 1));
  const py = (v) => box.y0 + box.h - (box.h * (v - bottom)) / (top - bottom);
  const valid = points.map((p, i) => [i, p]).filter(([, p]) => Number.isFinite(p.y));
  if (valid.length > 1) {
    svg.append(el("polyline", {
      points: valid.map(([i, p]) => `${px(i)},${py(p.y)}`).join(" "), fill: "none",
      stroke: PALETTE[0], "stroke-width": 2,
    }));
  }
  for (const [i, p] of valid) {
    const c = el("circle", { cx: px(i), cy: py(p.y), r: 4, fill: PALETTE[0], class: "point" });
    c.append(el("title", {}, `${p.label}: ${fmt(p.y, digits)}`));
    svg.append(c);
  }
  if (n) {
    const step = Math.max(1, Math.ceil(n / 10));
    points.forEach((p, i) => {
      if (i % step) return;
      svg.append(el("text", { x: px(i), y: box.y0 + box.h + 14, "text-anchor": "middle", class: "chart-tick", fill: "#1a1a1a" }, String(i + 1)));
    });
  }
  return svg;
}

/**
 * Several lines over a shared x axis: series [{name, points: [[x, y], …]}], one colour each;
 * ref: optional {value, label} drawn as a dashed horizontal line (e.g. the mean, 1).
 */
export function multiLine({ title, xLabel, yLabel, series, ref = null, width = 560, height = 260, digits = 2 }) {
  const xs = series.flatMap((s) => s.points.map((p) => p[0])).filter(Number.isFinite);
  const ys = series.flatMap((s) => s.points.map((p) => p[1])).filter(Number.isFinite);
  const x0v = xs.length ? Math.min(...xs) : 0;
  const x1v = xs.length ? Math.max(...xs) : 1;
  const yMax = niceMax(Math.max(ref ? ref.value * 1.15 : 0, ...ys, 0) * 1.05);
  const mean = (v) => (v.length ? v.reduce((a, b) => a + b, 0) / v.length : null);
  const desc = series.map((s) => `${s.name}: ${s.points.length} points, mean ${fmt(mean(s.points.map((p) => p[1]).filter(Number.isFinite)), digits)}`);
  if (ref) desc.push(`${ref.label}: ${fmt(ref.value, digits)}`);
  const svg = frame(title, desc.join("; ") + ".", width, height);
  const box = { x0: 56, y0: 34, w: width - 76, h: height - 34 - 58 };
  yAxis(svg, box, yMax, yLabel);
  const px = (x) => box.x0 + (x1v > x0v ? (box.w * (x - x0v)) / (x1v - x0v) : box.w / 2);
  const py = (y) => box.y0 + box.h - (box.h * y) / yMax;
  for (const x of [x0v, (x0v + x1v) / 2, x1v]) {
    svg.append(el("text", { x: px(x), y: box.y0 + box.h + 14, "text-anchor": "middle", class: "chart-tick", fill: "#1a1a1a" }, fmt(x, 1)));
  }
  svg.append(el("text", { x: box.x0 + box.w / 2, y: box.y0 + box.h + 30, "text-anchor": "middle", class: "chart-axis", fill: "#1a1a1a" }, xLabel));
  series.forEach((s, i) => {
    const pts = s.points.filter((p) => Number.isFinite(p[0]) && Number.isFinite(p[1]));
    if (!pts.length) return;
    const line = el("polyline", {
      points: pts.map((p) => `${px(p[0])},${py(p[1])}`).join(" "), fill: "none",
      stroke: PALETTE[i % PALETTE.length], "stroke-width": 2, class: "series-line",
    });
    line.append(el("title", {}, s.name));
    svg.append(line);
  });
  if (ref) {
    const y = py(ref.value);
    svg.append(el("line", { x1: box.x0, x2: box.x0 + box.w, y1: y, y2: y, stroke: "#b00020",
      "stroke-width": 1.5, "stroke-dasharray": "6 4", class: "ref-line" }));
    svg.append(el("text", { x: box.x0 + box.w - 4, y: y - 5, "text-anchor": "end", class: "chart-tick",
      fill: "#8a0018" }, `${ref.label} = ${fmt(ref.value, digits)}`));
  }
  legend(svg, series.map((s) => s.name), series.map((_, i) => PALETTE[i % PALETTE.length]), box.x0, height - 8);
  return svg;
}
