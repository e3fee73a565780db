/* Small SVG line plots for the dashboard: axes with round ticks, legend, hover read-out.
 *
 * PSPlot.lines(container, options) draws into `container` (replacing what was there):
 *   series:  [{name, x: [...], y: [...], color?, dash?, low?: [...], high?: [...]}]
 *            (null / non-finite points are skipped; with low and high, a shaded band around the line)
 *   xLabel, yLabel, height (px, default 300), equalAspect (same scale on both axes),
 *   markers: [{x, y, label, color}]  (single points, e.g. a target)
 *   hidden:  names of series drawn switched off (the legend toggles them)
 *   xFormat: function(x) -> text for the x read-out and tick labels
 * Each series is one <polyline class="series" data-series="NAME" data-points="N">; a band is one
 * <polygon class="band" data-series="NAME">.
 */
"use strict";

const PSPlot = (() => {
  const SVG_NS = "http://www.w3.org/2000/svg";
  const PALETTE = ["#1f6feb", "#d1242f", "#1a7f37", "#9a6700", "#8250df", "#0a7ea4", "#bc4c00", "#57606a",
                   "#bf3989", "#116329"];
  const MARGIN = {left: 64, right: 16, top: 12, bottom: 40};

  function esc(text) {
    return String(text).replace(/[&<>"']/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"})[c]);
  }

  function svg(tag, attrs, parent) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [key, value] of Object.entries(attrs || {})) node.setAttribute(key, value);
    if (parent) parent.appendChild(node);
    return node;
  }

  /** About `count` round tick values (1, 2, 5 x 10^k steps) covering [lo, hi]. */
  function ticks(lo, hi, count) {
    if (!(hi > lo)) return [lo];
    const raw = (hi - lo) / count;
    const magnitude = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 5, 10].map((m) => m * magnitude).find((s) => s >= raw) || raw;
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return out;
  }

  function formatTick(v) {
    const a = Math.abs(v);
    if (a !== 0 && (a >= 1e6 || a < 1e-3)) return v.toExponential(1);
    return String(Number(v.toPrecision(6)));
  }

  function extent(values, pad) {
    let lo = Infinity, hi = -Infinity;
    for (const v of values) { if (v < lo) lo = v; if (v > hi) hi = v; }
    if (!isFinite(lo)) return [0, 1];
    if (lo === hi) { const d = Math.abs(lo) * 0.05 || 1; return [lo - d, hi + d]; }
    const d = (hi - lo) * pad;
    return [lo - d, hi + d];
  }

  /** The finite (x, y) pairs of a series. */
  function points(series) {
    const out = [];
    const n = Math.min(series.x.length, series.y.length);
    for (let i = 0; i < n; i++) {
      const x = series.x[i], y = series.y[i];
      if (x !== null && y !== null && isFinite(x) && isFinite(y)) out.push([x, y]);
    }
    return out;
  }

  /** The finite (x, low, high) triples of a series' band. */
  function bandPoints(series) {
    const out = [];
    const n = Math.min(series.x.length, series.low.length, series.high.length);
    for (let i = 0; i < n; i++) {
      const x = series.x[i], lo = series.low[i], hi = series.high[i];
      if (x !== null && lo !== null && hi !== null && isFinite(x) && isFinite(lo) && isFinite(hi)) out.push([x, lo, hi]);
    }
    return out;
  }

  /** Index of the point whose x is nearest to `x` (points sorted by x). */
  function nearest(pts, x) {
    let lo = 0, hi = pts.length - 1;
    while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (pts[mid][0] < x) lo = mid; else hi = mid; }
    return Math.abs(pts[lo][0] - x) <= Math.abs(pts[hi][0] - x) ? lo : hi;
  }

  function lines(container, options) {
    const opts = Object.assign({height: 300, xLabel: "", yLabel: "", markers: [], hidden: [],
                                xFormat: formatTick}, options);
    const hidden = new Set(opts.hidden);
    container.classList.add("plot");
    container.innerHTML = "";
    const width = Math.max(320, container.clientWidth || 800);
    const height = opts.height;
    const root = svg("svg", {viewBox: `0 0 ${width} ${height}`, width, height, role: "img"}, container);
    const all = opts.series.map((s, i) => ({...s, color: s.color || PALETTE[i % PALETTE.length], pts: points(s),
                                            band: s.low && s.high ? bandPoints(s) : []}));
    const visible = all.filter((s) => !hidden.has(s.name));
    const xs = [], ys = [];
    for (const s of visible) for (const [x, y] of s.pts) { xs.push(x); ys.push(y); }
    for (const s of visible) for (const [x, lo, hi] of s.band) { xs.push(x); ys.push(lo, hi); }
    for (const m of opts.markers) { xs.push(m.x); ys.push(m.y); }
    // The legend sits above the plot area, in as many rows as it needs.
    const layout = [];
    let lx = MARGIN.left, ly = 10;
    for (const s of all) {
      const text = s.label || s.name;
      const itemWidth = 26 + 6.5 * text.length;
      if (lx > MARGIN.left && lx + itemWidth > width - MARGIN.right) { lx = MARGIN.left; ly += 15; }
      layout.push({s, x: lx, y: ly, text});
      lx += itemWidth;
    }
    const top = all.length ? ly + 12 : MARGIN.top;
    const plotW = width - MARGIN.left - MARGIN.right, plotH = height - top - MARGIN.bottom;
    let [x0, x1] = extent(xs, 0.02), [y0, y1] = extent(ys, 0.06);
    if (opts.equalAspect) {
      const scale = Math.max((x1 - x0) / plotW, (y1 - y0) / plotH);
      const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
      [x0, x1] = [cx - scale * plotW / 2, cx + scale * plotW / 2];
      [y0, y1] = [cy - scale * plotH / 2, cy + scale * plotH / 2];
    }
    const sx = (x) => MARGIN.left + (x - x0) / (x1 - x0) * plotW;
    const sy = (y) => top + (1 - (y - y0) / (y1 - y0)) * plotH;

    const grid = svg("g", {class: "grid"}, root);
    const axis = svg("g", {class: "axis"}, root);
    for (const t of ticks(x0, x1, Math.max(2, Math.round(plotW / 90)))) {
      svg("line", {x1: sx(t), x2: sx(t), y1: top, y2: top + plotH}, grid);
      svg("text", {x: sx(t), y: top + plotH + 15, "text-anchor": "middle"}, axis).textContent = opts.xFormat(t);
    }
    for (const t of ticks(y0, y1, Math.max(2, Math.round(plotH / 50)))) {
      svg("line", {x1: MARGIN.left, x2: MARGIN.left + plotW, y1: sy(t), y2: sy(t)}, grid);
      svg("text", {x: MARGIN.left - 6, y: sy(t) + 4, "text-anchor": "end"}, axis).textContent = formatTick(t);
    }
    svg("path", {d: `M${MARGIN.left},${top}V${top + plotH}H${MARGIN.left + plotW}`, fill: "none"}, axis);
    svg("text", {x: MARGIN.left + plotW / 2, y: height - 6, "text-anchor": "middle"}, axis).textContent = opts.xLabel;
    svg("text", {x: 12, y: top + plotH / 2, "text-anchor": "middle",
                 transform: `rotate(-90 12 ${top + plotH / 2})`}, axis).textContent = opts.yLabel;

    const clipId = `clip-${Math.random().toString(36).slice(2)}`;
    svg("rect", {x: MARGIN.left, y: top, width: plotW, height: plotH},
        svg("clipPath", {id: clipId}, svg("defs", {}, root)));
    const body = svg("g", {"clip-path": `url(#${clipId})`}, root);
    for (const s of all) {
      if (!s.band.length) continue;
      const outline = [...s.band.map(([x, , hi]) => [x, hi]), ...s.band.slice().reverse().map(([x, lo]) => [x, lo])];
      const band = svg("polygon", {class: "band", fill: s.color, "fill-opacity": 0.15, stroke: "none",
                                   "data-series": s.name,
                                   points: outline.map(([x, y]) => `${sx(x).toFixed(1)},${sy(y).toFixed(1)}`).join(" ")}, body);
      if (hidden.has(s.name)) band.setAttribute("visibility", "hidden");
    }
    for (const s of all) {
      const line = svg("polyline", {class: "series", stroke: s.color, "data-series": s.name,
                                    "data-points": s.pts.length,
                                    points: s.pts.map(([x, y]) => `${sx(x).toFixed(1)},${sy(y).toFixed(1)}`).join(" ")}, body);
      if (s.dash) line.setAttribute("stroke-dasharray", s.dash);
      if (hidden.has(s.name)) line.setAttribute("visibility", "hidden");
      if (s.pts.length === 1) {
        svg("circle", {cx: sx(s.pts[0][0]), cy: sy(s.pts[0][1]), r: 3, fill: s.color, class: "single"}, body);
      }
    }
    for (const m of opts.markers) {
      svg("circle", {cx: sx(m.x), cy: sy(m.y), r: 4, fill: m.color || "#24292f", class: "marker"}, body);
      if (m.label) svg("text", {x: sx(m.x) + 6, y: sy(m.y) - 6, class: "marker-label", "font-size": 11}, body).textContent = m.label;
    }
    if (!xs.length) {
      svg("text", {x: MARGIN.left + plotW / 2, y: top + plotH / 2, "text-anchor": "middle", class: "empty"},
          root).textContent = "no data yet";
    }

    const legend = svg("g", {class: "legend"}, root);
    for (const {s, x, y, text} of layout) {
      const item = svg("g", {class: hidden.has(s.name) ? "off" : "", "data-series": s.name}, legend);
      svg("rect", {x, y: y - 4, width: 14, height: 3, fill: s.color}, item);
      svg("text", {x: x + 18, y: y + 1}, item).textContent = text;
      item.addEventListener("click", () => {
        if (hidden.has(s.name)) hidden.delete(s.name); else hidden.add(s.name);
        if (opts.onToggle) opts.onToggle([...hidden]);
        lines(container, {...opts, hidden: [...hidden]});
      });
    }

    if (!opts.equalAspect && xs.length) addReadout(container, root, visible, {sx, x0, x1, top, plotW, plotH, opts});
    return root;
  }

  /** A vertical cursor and a tooltip with every visible series' value nearest to the mouse. */
  function addReadout(container, root, visible, ctx) {
    const {sx, x0, x1, top, plotW, plotH, opts} = ctx;
    const cursor = svg("line", {y1: top, y2: top + plotH, stroke: "#8c959f", "stroke-dasharray": "3 3",
                                visibility: "hidden"}, root);
    const tip = document.createElement("div");
    tip.className = "tooltip hidden";
    container.appendChild(tip);
    const overlay = svg("rect", {x: MARGIN.left, y: top, width: plotW, height: plotH, fill: "transparent"}, root);
    overlay.addEventListener("mousemove", (event) => {
      const box = root.getBoundingClientRect();
      const scale = box.width / root.viewBox.baseVal.width;
      const px = (event.clientX - box.left) / scale;
      const x = x0 + (px - MARGIN.left) / plotW * (x1 - x0);
      const rows = [];
      for (const s of visible) {
        if (!s.pts.length) continue;
        const [px_, py_] = s.pts[nearest(s.pts, x)];
        rows.push(`<span style="color:${s.color}">\u25A0</span> ${esc(s.label || s.name)}: ${formatTick(py_)}`);
        if (rows.length === 1) cursor.setAttribute("x1", sx(px_)), cursor.setAttribute("x2", sx(px_));
      }
      cursor.setAttribute("visibility", "visible");
      tip.innerHTML = `${esc(opts.xLabel)} ${esc(opts.xFormat(x))}<br>${rows.join("<br>")}`;
      tip.classList.remove("hidden");
      const left = (px + 14) * scale;
      tip.style.left = `${Math.min(left, box.width - tip.offsetWidth - 4)}px`;
      tip.style.top = `${(event.clientY - box.top) + 10}px`;
    });
    overlay.addEventListener("mouseleave", () => { cursor.setAttribute("visibility", "hidden"); tip.classList.add("hidden"); });
  }

  return {lines};
})();
