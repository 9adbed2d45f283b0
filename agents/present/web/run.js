// The run page (geomav.present.web.runview gives its data): the mission, a timeline of every
// (message, receiver) fate, the result beside the paper's model, and the check's invariants.
const COLOURS = {
  "delivered": "#2ca02c", "by repeat": "#17becf", "by pull": "#1f77b4", "by zenoh": "#aec7e8",
  "late": "#ff7f0e", "late: host lag": "#e377c2", "dropped by the link": "#d62728", "too weak": "#8c564b",
  "faded": "#c49c94", "collided": "#9e0142", "receiver transmitting": "#bcbd22", "queue overflow": "#7f7f7f",
  "duplicate": "#c7c7c7", "ignored": "#dbdb8d", "refused": "#9467bd", "malformed": "#000000",
};
const LABELS = { true: "#2ca02c", decoy: "#d62728", other: "#ff7f0e", none: "#7f7f7f" };
const VOTED = { true: ": the true waypoint", decoy: ": a decoy's", other: ": another" };
const { el, table, section, plot, fmt, count, select } = geomav;
const DRAWN_AT_ONCE = 20000;  // receptions past which the timeline opens on the first step alone
const LANE = 0.25;  // a MAV's row: its sends and pulls above its receptions and round ends, its decisions below

function draw(data) {
  header(data);
  missionMap(data.world);
  timeline(data.timeline, data.mission);
  result(data);
  checked(data.check);
}

function header(data) {
  const m = data.mission;
  document.body.append(el("h1", {}, data.title),
    el("p", { class: "muted" }, `algorithm ${m.algorithm} · n ${m.n} · m ${m.m} · k ${m.k} · seed ${m.seed} · ` +
      `${m.layout} decoys · recovery ${m.recovery} · ${m.channel ? "shared 802.11 channel" : "link model"} · ` +
      `dilation ${m.dilation} · records v${m.records_version} · ${m.recording}`),
    el("p", { class: "banner " + (m.success ? "good" : "bad"), id: "verdict" },
      m.success ? "success" : "failure", ": ", count("reached", m.reached), " of ", count("mavs", m.n),
      " MAVs reached the destination; ", count("steps", data.result.steps.length), " steps, ",
      count("decisions", m.decisions), " decisions"));
  if (m.warning) document.body.append(el("p", { class: "banner bad", id: "warning" }, "This recording: " + m.warning));
  const made = Object.entries(m.provenance);
  if (made.length) document.body.append(el("details", { id: "provenance" }, el("summary", {}, "where it was made"),
    table(["", ""], made)));
}

function missionMap(w) {
  const s = section("mission", "The mission: circles, places, decoys, every MAV's track, what each adopted");
  const steps = w.circles.map((c) => c[0]);
  const div = el("div", { class: "plot", id: "map", style: "height: 640px" });
  s.append(el("div", { class: "controls" }, select("f-map-step", "step", [["all", "all"],
    ...steps.map((x) => [x, `${x}: its circle, places and what was adopted; the tracks until its decisions`])],
  () => drawMap(div, w, document.getElementById("f-map-step").value))), div);
  drawMap(div, w, "all");
}

function drawMap(div, w, chosen) {
  const step = chosen === "all" ? null : Number(chosen);
  const of = (rows) => (step === null ? rows : rows.filter((r) => r[0] === step));
  const until = step === null ? Infinity : (w.step_ends[step] ?? Infinity);
  const disc = ([, x, y, r], dash, colour) => ({ type: "circle", xref: "x", yref: "y", x0: x - r, x1: x + r,
    y0: y - r, y1: y + r, line: { color: colour, dash, width: 1.2 } });
  const shapes = of(w.circles).map((c) => disc(c, "solid", "#1f77b4")).concat(
    of(w.decoy_circles).map((c) => disc(c, "dash", "#d62728")));
  const pts = (rows, name, marker) => ({ type: "scatter", mode: "markers", name, x: rows.map((r) => r[1]),
    y: rows.map((r) => r[2]), text: rows.map((r) => `step ${r[0]}`), marker });
  const traces = [pts(of(w.places), "places", { color: "#1f77b4", size: 6 }),
    pts(of(w.decoys), "decoys", { color: "#d62728", symbol: "x", size: 6 }),
    { type: "scatter", mode: "lines+markers+text", name: "true path", x: w.waypoints.map((p) => p[0]),
      y: w.waypoints.map((p) => p[1]), text: w.waypoints.map((_, i) => "p" + i), textposition: "top right",
      line: { color: "rgba(0,0,0,0.35)", width: 4 } }];
  Object.entries(w.tracks).forEach(([mav, all], i) => {
    const fixes = all.filter((f) => f[0] <= until);
    traces.push({ type: "scatter", mode: "lines", name: "tracks", legendgroup: "tracks", showlegend: i === 0,
      x: fixes.map((f) => f[1]), y: fixes.map((f) => f[2]), text: fixes.map((f) => `MAV ${mav} at ${fmt(f[0], 2)} s`),
      hoverinfo: "text", line: { width: 1, color: "rgba(44,160,44,0.5)" } });
  });
  for (const [label, colour] of Object.entries(LABELS)) {
    const rows = of(w.adopted).filter((a) => a[4] === label && a[2] !== null);
    if (rows.length) traces.push({ type: "scatter", mode: "markers", name: `adopted: ${label}`,
      x: rows.map((a) => a[2]),
      y: rows.map((a) => a[3]), text: rows.map((a) => `MAV ${a[1]} adopted at step ${a[0]}`),
      marker: { color: colour, symbol: "star", size: 9 } });
  }
  div.setAttribute("data-drawn", String(traces.reduce((n, tr) => n + tr.x.length, 0)));
  plot(div, traces, { shapes, xaxis: { title: { text: "east (m)" } },
    yaxis: { title: { text: "north (m)" }, scaleanchor: "x" } });
}

function timeline(t, mission) {
  const s = section("timeline", "Timeline: every message at every receiver, by fate and cause");
  const totals = t.outcomes.map((_, i) => t.rounds.counts.reduce((a, row) => a + row[i], 0));
  s.append(el("p", {}, count("receptions", t.kept), " receptions of messages", t.kept < t.records ?
    ` (of ${fmt(t.records)}: the rest are outside --mav/--step or name no message)` : "",
    t.heard_late ? ["; ", count("heard-late", t.heard_late), " frames heard too late on the channel (host lag)"] : ""),
  table(["outcome", "receptions"], t.outcomes.map((o, i) => [o, totals[i]]).filter((r) => r[1] > 0)
    .map(([o, c]) => [el("span", {}, el("span", { class: "swatch", style: `background:${COLOURS[o]}` }), o),
      count("outcome:" + o, c)]).concat(Object.entries(t.unnamed).map(([o, c]) => [`${o}, naming no message ` +
      "(not on the timeline)", count("unnamed:" + o, c)])), { id: "outcomes" }));
  if (!t.detail) return aggregated(s, t);
  const ctl = el("div", { class: "controls" });
  const steps = [...new Set(t.received.step)].sort((a, b) => a - b);
  const mavs = [...Array(mission.n).keys()];
  ctl.append(select("f-step", "step", [["all", "all"], ...steps.map((x) => [x, x])], redraw),
    select("f-kind", "round", [["all", "both"], ["0", "share"], ["1", "vote"]], redraw),
    select("f-mav", "MAV", [["all", "all"], ...mavs.map((x) => [x, x])], redraw));
  const fates = el("div", { class: "controls fates", id: "f-fates" });
  t.outcomes.forEach((o, i) => { if (totals[i]) fates.append(el("label", {}, el("input", { type: "checkbox",
    checked: "", value: i, "data-outcome": o, on: { change: redraw } }), el("span", { class: "swatch",
    style: `background:${COLOURS[o]}` }), o)); });
  const div = el("div", { class: "plot", id: "timeline-plot", style: "height: 560px" });
  s.append(ctl, fates, div);
  if (t.kept > DRAWN_AT_ONCE && steps.length) document.getElementById("f-step").value = String(steps[0]);
  function redraw() { drawTimeline(div, t, mission, filters()); }
  redraw();
}

function filters() {
  const v = (id) => document.getElementById(id).value;
  const checked = [...document.querySelectorAll("#f-fates input:checked")].map((x) => Number(x.value));
  return { step: v("f-step") === "all" ? null : Number(v("f-step")), kind: v("f-kind") === "all" ? null :
    Number(v("f-kind")), mav: v("f-mav") === "all" ? null : Number(v("f-mav")), outcomes: new Set(checked) };
}

function drawTimeline(div, t, mission, f) {
  const r = t.received, kinds = t.kinds;
  const keep = (step, kind, mav) => (f.step === null || step === f.step) && (f.kind === null || kind === f.kind) &&
    (f.mav === null || mav === f.mav);
  const traces = [];
  let drawn = 0;
  t.outcomes.forEach((o, oi) => {
    if (!f.outcomes.has(oi)) return;
    const idx = [];
    for (let i = 0; i < r.t.length; i++) if (r.outcome[i] === oi && keep(r.step[i], r.kind[i], r.to[i])) idx.push(i);
    if (!idx.length) return;
    drawn += idx.length;
    traces.push({ type: "scatter", mode: "markers", name: o, x: idx.map((i) => r.t[i]), y: idx.map((i) => r.to[i]),
      marker: { color: COLOURS[o], size: 5 }, hoverinfo: "text", text: idx.map((i) =>
        `MAV ${r.to[i]} ← ${r.from[i]} · step ${r.step[i]} ${kinds[r.kind[i]]} · ${o}` +
        (t.reasons[r.reason[i]] ? ` (${t.reasons[r.reason[i]]})` : "") + ` · copy ${r.copy[i]} · ${r.size[i]} B` +
        (r.delay[i] === null ? "" : ` · delay ${fmt(r.delay[i])} ms`) +
        (r.lag[i] === null ? "" : ` · host lag ${fmt(r.lag[i])} ms`) + ` · at ${fmt(r.t[i], 4)} s`) });
  });
  traces.push(...events(t, keep, f));
  const shapes = t.deadlines.filter(([step, kind]) => (f.step === null || step === f.step) &&
    (f.kind === null || kind === f.kind)).map(([, , , at]) => ({ type: "line", xref: "x", yref: "paper", x0: at, x1: at,
    y0: 0, y1: 1, line: { color: "#555", dash: "dot", width: 1 } }));
  const xs = traces.flatMap((tr) => tr.x);
  const lo = xs.reduce((a, x) => Math.min(a, x), Infinity), hi = xs.reduce((a, x) => Math.max(a, x), -Infinity);
  const pad = Math.max((hi - lo) * 0.03, 0.005);
  div.setAttribute("data-drawn", String(drawn));
  plot(div, traces, { shapes, xaxis: { title: { text: "seconds since the first send (dotted: each " +
    "round's deadline; double-click to see them all)" }, range: xs.length ? [lo - pad, hi + pad] : undefined },
    yaxis: { title: { text: "MAV (▲ sent, ● received, | round ended, ★ adopted)" }, autorange: "reversed",
      dtick: mission.n <= 30 ? 1 : undefined } });
}

function events(t, keep, f) {
  // What the MAVs did besides receiving: sends and pulls (above a MAV's row), round ends, adoptions (below).
  const kinds = t.kinds, traces = [];
  const sent = t.sent, si = [];
  for (let i = 0; i < sent.t.length; i++) if (keep(sent.step[i], sent.kind[i], sent.mav[i])) si.push(i);
  traces.push({ type: "scatter", mode: "markers", name: "sent (a vote: coloured by what it is for)",
    x: si.map((i) => sent.t[i]), y: si.map((i) => sent.mav[i] - LANE),
    marker: { symbol: "triangle-up", size: 7, color: si.map((i) => (sent.vote[i] ? LABELS[sent.vote[i]] : "#444")) },
    hoverinfo: "text", text: si.map((i) => `MAV ${sent.mav[i]} sent · step ${sent.step[i]} ` +
      `${kinds[sent.kind[i]]} · ` +
      `${sent.what[i]}${VOTED[sent.vote[i]] || ""} · copy ${sent.copy[i]} · ` +
      `${sent.size[i]} B · at ${fmt(sent.t[i], 4)} s`) });
  const q = t.pulls, PULLS = { asked: ["diamond-open", "#1f77b4"], served: ["diamond", "#1f77b4"],
    dropped: ["x-thin-open", "#d62728"], refused: ["x-thin-open", "#9467bd"], malformed: ["x-thin-open", "#000"] };
  for (const [role, [symbol, colour]] of Object.entries(PULLS)) {
    const qi = [];
    for (let i = 0; i < (q.t || []).length; i++) {
      if (q.role[i] === role && keep(q.step[i], q.kind[i], q.mav[i])) qi.push(i);
    }
    if (qi.length) traces.push({ type: "scatter", mode: "markers", name: `pull ${role}`, x: qi.map((i) => q.t[i]),
      y: qi.map((i) => q.mav[i] - LANE), marker: { symbol, color: colour, size: 8 }, hoverinfo: "text",
      text: qi.map((i) => `MAV ${q.mav[i]}: pull ${role}, step ${q.step[i]} ${kinds[q.kind[i]]}, attempt ` +
        `${q.attempt[i]}: ${q.requester[i]} asks ${q.responder[i] === null ? "every holder" : q.responder[i]} for ` +
        `${q.origin[i]}'s` + (q.reason[i] ? ` (${q.reason[i]})` : "")) });
  }
  const e = t.ends, ei = [];
  for (let i = 0; i < (e.t || []).length; i++) if (keep(e.step[i], e.kind[i], e.mav[i])) ei.push(i);
  if (ei.length) traces.push({ type: "scatter", mode: "markers", name: "round ended", x: ei.map((i) => e.t[i]),
    y: ei.map((i) => e.mav[i]), marker: { symbol: "line-ns-open", color: "#000", size: 11 }, hoverinfo: "text",
    text: ei.map((i) => `MAV ${e.mav[i]}: step ${e.step[i]} ${kinds[e.kind[i]]} round ${e.end[i]}, held ` +
      `${e.held[i]} of ${e.awaited[i]} awaited`) });
  const d = t.decisions, di = [];
  for (let i = 0; i < (d.t || []).length; i++) {
    if (keep(d.step[i], f.kind, d.mav[i])) di.push(i);  // adopted at its step, whichever round is shown
  }
  for (const [label, colour] of Object.entries(LABELS)) {
    const li = di.filter((i) => d.label[i] === label);
    if (li.length) traces.push({ type: "scatter", mode: "markers", name: `adopted: ${label}`, x: li.map((i) => d.t[i]),
      y: li.map((i) => d.mav[i] + LANE), marker: { symbol: "star", size: 10, color: colour }, hoverinfo: "text",
      text: li.map((i) => `MAV ${d.mav[i]} decided step ${d.step[i]}: ${label} waypoint (from ${d.source[i]}, ` +
        `support ${d.support[i]}; share round ${d.share_end[i]}, vote round ${d.vote_end[i]})`) });
  }
  return traces;
}

function aggregated(s, t) {
  s.append(el("p", { class: "banner", id: "aggregated" }, t.note));
  const labels = t.rounds.groups.map(([step, kind]) => `${step} ${t.kinds[kind]}`);
  const bars = el("div", { class: "plot", id: "timeline-plot" });
  const heat = el("div", { class: "plot", id: "timeline-heat", style: "height: 560px" });
  s.append(bars, heat);
  const traces = t.outcomes.map((o, i) => ({ type: "bar", name: o, x: labels, y: t.rounds.counts.map((c) => c[i]),
    marker: { color: COLOURS[o] } })).filter((tr) => tr.y.some((v) => v > 0));
  bars.setAttribute("data-drawn", String(t.kept));
  plot(bars, traces, { barmode: "stack", xaxis: { title: { text: "round (step, kind)" } },
    yaxis: { title: { text: "receptions" } } });
  const z = t.rounds.mavs.map(() => labels.map(() => null));
  const row = new Map(t.rounds.mavs.map((m, i) => [m, i]));
  const col = new Map(t.rounds.groups.map(([a, b], i) => [`${a},${b}`, i]));
  for (const [mav, step, kind, share] of t.rounds.delivered) z[row.get(mav)][col.get(`${step},${kind}`)] = share;
  plot(heat, [{ type: "heatmap", x: labels, y: t.rounds.mavs, z, zmin: 0, zmax: 1,
    colorscale: [[0, "#d62728"], [0.5, "#ffd92f"], [1, "#2ca02c"]],
    colorbar: { title: { text: "delivered" } },
    hovertemplate: "MAV %{y}, round %{x}: %{z:.0%} delivered<extra></extra>" }],
  { xaxis: { title: { text: "round" } }, yaxis: { title: { text: "receiving MAV" }, autorange: "reversed" } });
}

function result(data) {
  const res = data.result, s = section("result", "The result, step by step, beside the paper's model");
  const byStep = new Map(data.paper.map((p) => [p.step, p]));
  const busy = res.channel ? ["channel busy, share / vote (ms)"] : [];
  s.append(table(["step", "adopted the true waypoint", "agreement", "exact model", "choices", "delivered", "dropped",
    "late", "duplicates", "rounds at a deadline", ...busy], res.steps.map((st) => [st.step,
    count(`correct:${st.step}`, st.correct), fmt(st.agreement), fmt(byStep.get(st.step)?.exact),
    st.choices.map((c) => `${c.agents} ${c.label}`).join(", "), st.delivered, st.dropped, st.late, st.duplicates,
    st.deadlines, ...(res.channel ? [(byStep.get(st.step)?.busy_ms || []).map((x) => fmt(x, 1)).join(" / ")] : [])]),
  { id: "steps" }));
  const div = el("div", { class: "plot", id: "paper-plot", style: "height: 320px" });
  s.append(div);
  plot(div, [{ type: "bar", name: "share of MAVs right", x: data.paper.map((p) => p.step),
    y: data.paper.map((p) => p.share), marker: { color: "#2ca02c" } }, { type: "scatter", mode: "lines+markers",
    name: "exact model: P[the swarm is right] (every message delivered)", x: data.paper.map((p) => p.step),
    y: data.paper.map((p) => p.exact), line: { dash: "dot", color: "#000" } }],
  { xaxis: { title: { text: "step" }, dtick: 1 }, yaxis: { title: { text: "share" }, range: [0, 1.05] } });
  const fid = res.fidelity;
  if (fid) s.append(el("h3", {}, "Fidelity: did the host keep up with the model?"),
    el("p", { class: "banner " + (fid.verdict === "faithful" ? "good" : "bad"), id: "fidelity" }, fid.verdict,
      fid.lag_p99_ms === null ? "" : ` · host lag p50 ${fmt(fid.lag_p50_ms)} ms, p99 ${fmt(fid.lag_p99_ms)} ms`,
      ` · ${fid.host_late} late by the host, ${fid.model_late} by the model`),
    el("ul", { class: "findings" }, fid.findings.map((x) => el("li", {}, x))));
  if (res.channel) s.append(el("h3", {}, "The shared channel"), table(["setting", "value"],
    Object.entries(data.mission.channel_settings).map(([k, v]) => [k, fmt(v)]), { id: "channel" }),
  table(["lost by", "(frame, receiver) pairs"],
    Object.entries(res.lost_by).map(([k, v]) => [k, count("lost:" + k, v)])));
  if (res.failure) s.append(el("p", { class: "banner bad" }, "The run failed: " + res.failure));
}

function checked(c) {
  const s = section("check", "geomav check: the invariants");
  if (c.error) return s.append(el("p", { class: "banner bad", id: "check-error" }, "check could not run: " + c.error));
  s.append(el("p", { class: "banner " + (c.ok ? "good" : "bad"), id: "check-ok" }, c.ok ? "every invariant holds" :
    `${c.findings.length} violation(s)`),
  table(["invariant", "checked", "violated"], Object.entries(c.invariants).map(([k, v]) => [k, v.checked,
    count("violated:" + k, v.violated)])),
  el("ul", { class: "findings" }, c.findings.slice(0, 200).map((v) => el("li", {}, `${v.invariant}: ` +
    `${v.agent === null ? "" : "MAV " + v.agent + ", "}${v.step === null ? "" : "step " + v.step + ": "}${v.what}`))),
  c.not_checked.length ? el("p", { class: "muted" }, "not checked: " + c.not_checked.join("; ")) : "");
}
