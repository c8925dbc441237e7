// Drawing the run plots from their JSON endpoints with Plotly (loaded as a classic script).

const layoutBase = { margin: { l: 60, r: 20, t: 30, b: 45 }, font: { size: 12 } };
const config = { responsive: true, displaylogo: false };

export const TIMESPACE_COLORSCALE = "Viridis";

export function drawTimespace(element, data, title) {
  const trace = {
    type: "heatmap",
    x: data.time,
    y: data.position,
    z: data.speed,
    zmin: 0,
    zmax: data.speed_max,
    // Viridis: perceptually uniform and readable with any colour vision (a red-to-green scale is
    // not): slow (stopped in a wave) is dark purple, free flow bright yellow.
    colorscale: TIMESPACE_COLORSCALE,
    colorbar: { title: { text: "speed [m/s]" } },
    hovertemplate: "t=%{x:.0f} s<br>x=%{y:.0f} m<br>v=%{z:.1f} m/s<extra></extra>",
  };
  return Plotly.react(element, [trace], {
    ...layoutBase,
    title: { text: title },
    xaxis: { title: { text: "time [s]" } },
    yaxis: { title: { text: "position [m]" } },
  }, config);
}

export function drawHistograms(element, data) {
  const traces = data.histograms.map((h, i) => ({
    type: "bar",
    name: `${h.label} [${h.unit}]`,
    x: h.x,
    y: h.count,
    xaxis: `x${i + 1}`,
    yaxis: `y${i + 1}`,
  }));
  const layout = { ...layoutBase, grid: { rows: 1, columns: Math.max(traces.length, 1), pattern: "independent" } };
  data.histograms.forEach((h, i) => {
    layout[`xaxis${i + 1}`] = { title: { text: `${h.label} [${h.unit}]` } };
    layout[`yaxis${i + 1}`] = { title: { text: h.counts } }; // "vehicles" or "samples", from the SQL
  });
  return Plotly.react(element, traces, layout, config);
}

function band(x, series, name, color, axis) {
  const upper = series.mean.map((m, i) => (m === null ? null : m + (series.std[i] || 0)));
  const lower = series.mean.map((m, i) => (m === null ? null : m - (series.std[i] || 0)));
  const common = { x, xaxis: axis.x, yaxis: axis.y, type: "scatter", mode: "lines" };
  return [
    { ...common, y: upper, line: { width: 0 }, showlegend: false, hoverinfo: "skip" },
    { ...common, y: lower, line: { width: 0 }, fill: "tonexty", fillcolor: color.replace("1)", "0.2)"),
      showlegend: false, hoverinfo: "skip" },
    { ...common, y: series.mean, name, line: { color } },
  ];
}

export function drawProfiles(element, profile, baseline) {
  const traces = [];
  const layout = { ...layoutBase, grid: { rows: profile.series.length, columns: 1, pattern: "independent" },
    height: 220 * profile.series.length };
  profile.series.forEach((s, i) => {
    const axis = { x: `x${i + 1}`, y: `y${i + 1}` };
    traces.push(...band(profile.x, s, `${s.label} (run)`, "rgba(31,119,180,1)", axis));
    const b = baseline && baseline.series.find((bs) => bs.name === s.name);
    if (b) traces.push(...band(baseline.x, b, `${s.label} (baseline)`, "rgba(120,120,120,1)", axis));
    layout[`xaxis${i + 1}`] = { title: { text: `${profile.x_label} [${profile.x_unit}]` } };
    layout[`yaxis${i + 1}`] = { title: { text: `${s.label} [${s.unit}]` } };
  });
  return Plotly.react(element, traces, layout, config);
}

export function drawFlow(element, flow, baseline) {
  const traces = [
    { type: "scatter", mode: "lines", name: "inflow (run)", x: flow.time, y: flow.inflow },
    { type: "scatter", mode: "lines", name: "outflow (run)", x: flow.time, y: flow.outflow },
  ];
  if (baseline) {
    traces.push({ type: "scatter", mode: "lines", name: "inflow (baseline)", x: baseline.time,
      y: baseline.inflow, line: { dash: "dot" } });
    traces.push({ type: "scatter", mode: "lines", name: "outflow (baseline)", x: baseline.time,
      y: baseline.outflow, line: { dash: "dot" } });
  }
  return Plotly.react(element, traces, { ...layoutBase, xaxis: { title: { text: "time [s]" } },
    yaxis: { title: { text: "flow [veh/h]" } } }, config);
}

export function drawRegions(element, regions, baseline) {
  const traces = [{ type: "bar", name: "run", x: regions.labels, y: regions.percent }];
  if (baseline) traces.push({ type: "bar", name: "baseline", x: baseline.labels, y: baseline.percent });
  return Plotly.react(element, traces, { ...layoutBase, barmode: "group",
    yaxis: { title: { text: "samples [%]" } } }, config);
}
