// What both pages draw with: elements, tables, sections and Plotly's call with geomav's settings.
const geomav = (() => {
  const el = (tag, attrs = {}, ...children) => {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (k === "on") for (const [ev, f] of Object.entries(v)) node.addEventListener(ev, f);
      else if (v !== null && v !== undefined) node.setAttribute(k, v);
    }
    for (const c of children.flat()) if (c !== null && c !== undefined) node.append(c instanceof Node ? c : String(c));
    return node;
  };
  const table = (head, rows, attrs = {}) =>
    el("table", attrs, el("thead", {}, el("tr", {}, head.map((h) => el("th", {}, h)))),
      el("tbody", {}, rows.map((r) => el("tr", {}, r.map((c) => el("td", {}, c))))));
  const section = (id, title, ...children) => {
    const s = el("section", { id }, el("h2", {}, title), ...children);
    document.body.append(s);
    return s;
  };
  const plot = (div, traces, layout, extra = {}) =>
    Plotly.react(div, traces, Object.assign({ margin: { t: 30, r: 10, b: 45, l: 55 }, hovermode: "closest",
      legend: { orientation: "h", y: -0.2 } }, layout), Object.assign({ displaylogo: false, responsive: true }, extra));
  const fmt = (x, digits = 3) => (x === null || x === undefined ? "–" : typeof x === "number" ?
    (Number.isInteger(x) ? x.toLocaleString("en") : x.toFixed(digits)) : String(x));
  const count = (name, value) => el("span", { "data-count": name }, fmt(value));
  const select = (id, label, options, onchange) => el("label", {}, label + " ",
    el("select", { id, on: { change: onchange } }, options.map(([v, text]) => el("option", { value: v }, text))));
  return { el, table, section, plot, fmt, count, select };
})();
