// The study page (geomav.present.web.studyview gives its data): a Monte Carlo study's success against
// n beside the models, a sweep's flown runs per cell, or the authors' Figure 7 as box plots.
const { el, table, section, plot, fmt, count, select } = geomav;
const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"];
const SYMBOLS = ["circle", "square", "diamond", "triangle-up", "x", "cross", "star", "triangle-down", "pentagon",
  "hexagon"];
const MODEL_DASH = { "exact model": "dot", "paper's model": "dash",
  "exact model at the channel's delivery": "dashdot" };
// Plotly.js 3 and later read an axis title as { text }: a bare string leaves the axis untitled.

function draw(data) {
  header(data);
  ({ montecarlo, sweep, authors })[data.kind](data);
}

// An algorithm's colour, the same on every page (1 blue, 2 orange, ...); a plug-in rule's by its place.
function colourOf(data, algorithm) {
  const at = Number.isInteger(algorithm) ? algorithm - 1 : data.algorithms.indexOf(algorithm);
  return PALETTE[((at % PALETTE.length) + PALETTE.length) % PALETTE.length];
}

// A colour darkened (amount < 0) or lightened (amount > 0) by a share of the way to black or white.
function shade(hex, amount) {
  const to = amount < 0 ? 0 : 255, a = Math.abs(amount);
  const rgb = [1, 3, 5].map((i) => Math.round(parseInt(hex.slice(i, i + 2), 16) * (1 - a) + to * a));
  return `rgb(${rgb.join(",")})`;
}

function header(data) {
  const scalars = Object.entries(data.setup).filter(([, v]) => v !== null && typeof v !== "object");
  document.body.append(el("h1", {}, data.title),
    el("p", { class: "muted" }, [data.path, ...scalars.map(([k, v]) => `${k} ${fmt(v)}`)].join(" · ")));
}

function metricSelect(data, onchange) {
  return select("f-metric", "measure", data.metrics.map((m) => [m, m.replaceAll("_", " ")]), onchange);
}

function montecarlo(data) {
  const first = data.plots[data.x];
  document.body.append(el("p", { id: "counts" }, count("points", data.rows), " points in ",
    count("series", first.series.length), " series · algorithms ", data.algorithms.join(", "), " · n ",
    data.ns.join(", "), data.by.length ? " · varied: " + data.by.join(", ") : ""));
  const s = section("study", "Mission success: the emulation (95 % intervals) beside the exact and the paper's models");
  const ctl = el("div", { class: "controls" }, metricSelect(data, redraw));
  const axes = Object.keys(data.plots);
  if (axes.length > 1) ctl.append(select("f-x", "against", axes.map((a) => [a, a]), redraw));
  const div = el("div", { class: "plot", id: "study-plot", style: "height: 600px" });
  const points = el("details", { id: "points" });
  s.append(ctl, el("p", { class: "muted" }, "dotted: the exact model, dashed: the paper's, dash-dot: the exact model at the " +
    "delivery the shared channel measured (drawn for success; " +
    "a model is drawn once for the series that share it); click a legend entry to hide it, double-click to " +
    "keep it alone"), div, points);
  if (axes.length > 1) document.getElementById("f-x").value = data.x;
  function redraw() {
    const metric = document.getElementById("f-metric").value;
    const view = data.plots[axes.length > 1 ? document.getElementById("f-x").value : data.x];
    drawPoints(div, data, view, metric);
    points.replaceChildren(el("summary", {}, "every point"), pointsTable(view, metric));
  }
  redraw();
}

function drawPoints(div, data, view, metric) {
  const seen = new Map(), traces = [];
  for (const s of view.series) {
    const i = seen.get(s.algorithm) || 0, of = view.series.filter((t) => t.algorithm === s.algorithm).length;
    seen.set(s.algorithm, i + 1);
    const colour = shade(colourOf(data, s.algorithm), of > 1 ? -0.35 + (0.8 * i) / (of - 1) : 0);
    const y = s.y[metric], bars = metric === "success";
    traces.push({ type: "scatter", mode: "lines+markers", name: s.name, x: s.x, y,
      line: { color: colour, width: 1.5 }, marker: { color: colour, symbol: SYMBOLS[i % SYMBOLS.length], size: 7 },
      error_y: bars ? { type: "data", array: s.high.map((h, j) => h - y[j]),
        arrayminus: s.low.map((l, j) => y[j] - l), thickness: 1, width: 3 } : { visible: false },
      hovertemplate: `${s.name}<br>${view.x} %{x}: ${metric} %{y:.4f}<extra></extra>` });
  }
  if (metric === "success") for (const m of view.models) traces.push({ type: "scatter", mode: "lines+markers",
    name: m.name, x: m.x, y: m.y, connectgaps: true,
    line: { color: colourOf(data, m.algorithm), dash: MODEL_DASH[m.model], width: 1.2 },
    marker: { size: 3, color: colourOf(data, m.algorithm) }, opacity: 0.75,
    hovertemplate: `${m.name}<br>${view.x} %{x}: %{y:.4f}<extra></extra>` });
  div.setAttribute("data-drawn", String(traces.length));
  plot(div, traces, { xaxis: { title: { text: view.x === "n" ? "swarm size n" : view.x } },
    yaxis: { title: { text: metric.replaceAll("_", " ") }, range: metric === "success" ? [-0.03, 1.03] : undefined },
    legend: { orientation: "v", x: 1.02, y: 1, font: { size: 11 } }, margin: { t: 30, r: 10, b: 50, l: 60 } });
}

function pointsTable(view, metric) {
  const extra = metric === "success" ? [] : [metric];
  return table(["series", view.x, "success", "95 % interval", ...extra], view.series.flatMap((s) => s.x.map((x, j) =>
    [s.name, fmt(x), fmt(s.y.success[j]), `${fmt(s.low[j])} – ${fmt(s.high[j])}`,
      ...extra.map((m) => fmt(s.y[m][j]))])));
}

function sweep(data) {
  document.body.append(el("p", { id: "counts" }, count("runs", data.rows), " runs in ", count("cells",
    data.cells.length), " cells · algorithms ", data.algorithms.join(", "), data.by.length ? " · varied: " +
    data.by.join(", ") : "", data.failed ? ["; ", count("failed", data.failed), " failed to fly (left out)"] : ""));
  const s = section("study", "Every flown run, per cell: one box a cell, one point a run");
  const div = el("div", { class: "plot", id: "study-plot", style: "height: 520px" });
  const rate = el("div", { class: "plot", id: "success-plot", style: "height: 380px" });
  const cells = el("details", { id: "cells" });
  s.append(el("div", { class: "controls" }, metricSelect(data, redraw)), div,
    el("h3", {}, "Mission success per cell (95 % Wilson interval)"), rate, cells);
  // a cell's settings one under the other, in the axis title's order
  const tick = (c) => data.by.length ? data.by.map((k) => String(c.group[k])).join("<br>") : c.label;
  const labels = [...new Set(data.cells.map(tick))];
  const axis = { categoryarray: labels, categoryorder: "array", tickangle: 0, automargin: true };
  const legend = { orientation: "h", x: 0, y: 1.02, yanchor: "bottom" };
  const byAlg = data.algorithms.map((a) => [a, data.cells.filter((c) => c.algorithm === a)]);
  function redraw() {
    const metric = document.getElementById("f-metric").value;
    const traces = byAlg.map(([a, cells]) => ({ type: "box", name: cells[0].name.split(" · ")[0],
      x: cells.flatMap((c) => c.values[metric].map(() => tick(c))), y: cells.flatMap((c) => c.values[metric]),
      text: cells.flatMap((c) => c.seeds.map((seed) => `${c.name}: seed ${seed}`)), boxpoints: "all", jitter: 0.4,
      pointpos: 0, marker: { color: colourOf(data, a), size: 4 }, line: { color: colourOf(data, a), width: 1.2 },
      hovertemplate: `%{text}<br>${metric} %{y}<extra></extra>` }));
    div.setAttribute("data-drawn", String(traces.length));
    plot(div, traces, { boxmode: "group", legend, xaxis: { ...axis, title: { text: data.by.join(" · ") } },
      yaxis: { title: { text: metric.replaceAll("_", " ") } } });
    cells.replaceChildren(el("summary", {}, "every cell"), cellsTable(data, metric));
  }
  redraw();
  plot(rate, byAlg.map(([a, cells]) => ({ type: "bar", name: cells[0].name.split(" · ")[0],
    x: cells.map(tick), y: cells.map((c) => c.success), marker: { color: colourOf(data, a) },
    error_y: { type: "data", array: cells.map((c) => c.high - c.success),
      arrayminus: cells.map((c) => c.success - c.low) },
    customdata: cells.map((c) => `${c.successes} of ${c.runs}`),
    hovertemplate: "%{x}: %{y:.2f} (%{customdata})<extra></extra>" })),
  { barmode: "group", legend, xaxis: axis, yaxis: { title: { text: "success rate" },
    range: [0, 1.05] } });
}

function cellsTable(data, metric) {
  return table(["cell", "runs", "failed to fly", "succeeded", "success", "95 % interval", `median ${metric}`],
    data.cells.map((c) => [c.name, c.runs, c.failed, c.successes, fmt(c.success), `${fmt(c.low)} – ${fmt(c.high)}`,
      fmt(median(c.values[metric]))]));
}

function authors(data) {
  const reps = data.panels[0].model_rates[0].length, flown = data.panels[0].emulation_rates[0].length;
  document.body.append(el("p", { id: "counts" }, count("points", data.rows), " points · algorithms ",
    data.algorithms.join(", "), " · n ", data.ns.join(", "), " · ", count("repetitions", reps),
    " repetitions of the model, ", count("emulated", flown), " of the emulation a point"));
  const s = section("study", "Figure 7 as published: per-step success rates, the model (black) beside the emulation");
  const rows = Math.ceil(data.panels.length / 2);
  const div = el("div", { class: "plot", id: "study-plot", style: `height: ${440 * rows}px` });
  s.append(el("p", { class: "muted" }, "black boxes: the authors' model, one rate a repetition; coloured: the " +
    "emulation (boxes from five repetitions, else one dot each), its pooled success (diamond, 95 % interval); " +
    "dash-dot: the exact model"), div, el("details", { id: "points" }, el("summary", {}, "every point"),
    table(["algorithm", "n", "model median", "emulation success", "95 % interval", "exact"], data.panels.flatMap((p) =>
      p.n.map((n, j) => [p.name, n, fmt(median(p.model_rates[j])), fmt(p.success[j]), `${fmt(p.low[j])} – ` +
        `${fmt(p.high[j])}`, fmt(p.exact[j])])))));
  const traces = [], layout = { grid: { rows, columns: Math.min(2,
    data.panels.length), pattern: "independent" }, legend: { orientation: "h", y: -0.08 },
  margin: { t: 20, r: 10, b: 60, l: 60 } };
  data.panels.forEach((p, k) => {
    traces.push(...panel(p, k, colourOf(data, p.algorithm)));
    const letter = "abcdefghijklmnopqrstuvwxyz"[k % 26];
    layout[`xaxis${k ? k + 1 : ""}`] = { tickvals: p.n.map((_, i) => i), ticktext: p.n.map((n) => `n=${n}`),
      title: { text: `(${letter}) Algorithm ${p.algorithm}, m=${p.m}` + (p.t === null ? "" : `, q=${fmt(p.q)}, ` +
        `t=${p.t}`), font: { size: 12 } } };
    layout[`yaxis${k ? k + 1 : ""}`] = { title: { text: "success rate" } };
  });
  div.setAttribute("data-drawn", String(traces.length));
  plot(div, traces, layout);
}

function median(values) {
  const s = values.filter((x) => x !== null).sort((a, b) => a - b), h = s.length / 2;
  return s.length ? (s.length % 2 ? s[Math.floor(h)] : (s[h - 1] + s[h]) / 2) : null;
}

// One panel's traces: the model's boxes, the emulation's boxes or dots and pooled success, the exact model.
function panel(p, k, colour) {
  const axes = { xaxis: "x" + (k ? k + 1 : ""), yaxis: "y" + (k ? k + 1 : "") }, at = p.n.map((_, i) => i);
  const flown = at.filter((i) => p.flown[i]), boxes = flown.length && p.emulation_rates[flown[0]].length >= 5;
  const out = [{ type: "box", name: "model (the authors' simulation)", legendgroup: "model", showlegend: k === 0,
    x: p.model_rates.flatMap((r, i) => r.map(() => i - 0.18)), y: p.model_rates.flat(), width: 0.3,
    boxpoints: "outliers", marker: { color: "#000", size: 3 },
    line: { color: "#000", width: 1 }, fillcolor: "rgba(0,0,0,0.05)", ...axes }];
  const rates = { x: flown.flatMap((i) => p.emulation_rates[i].map(() => i + 0.18)),
    y: flown.flatMap((i) => p.emulation_rates[i]) };
  out.push(boxes ? { type: "box", name: `${p.name}: emulation`, legendgroup: p.name, ...rates, width: 0.3,
    marker: { color: colour, size: 3 }, line: { color: colour, width: 1 }, ...axes } : { type: "scatter",
    mode: "markers", name: `${p.name}: emulation`, legendgroup: p.name, ...rates, marker: { color: colour, size: 6 },
    ...axes });
  out.push({ type: "scatter", mode: "markers", name: `${p.name}: pooled success`, legendgroup: p.name,
    showlegend: false, x: flown.map((i) => i + 0.18), y: flown.map((i) => p.success[i]),
    error_y: { type: "data", array: flown.map((i) => p.high[i] - p.success[i]), arrayminus: flown.map((i) =>
      p.success[i] - p.low[i]), color: colour }, marker: { symbol: "diamond-open", size: 9, color: colour,
      line: { width: 2 } }, hovertemplate: "pooled success %{y:.4f}<extra></extra>", ...axes },
  { type: "scatter", mode: "lines", name: "exact model", legendgroup: "exact", showlegend: k === 0, x: at, y: p.exact,
    line: { color: "#555", dash: "dashdot", width: 1 }, ...axes });
  return out;
}
