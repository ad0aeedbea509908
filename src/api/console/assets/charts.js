// Plain SVG, drawn in viewBox units (the CSS scales the whole chart to its box): no chart library, since
// nothing may come from another host and there is no build step to bundle one.

import { clear, s } from './dom.js';
import { fmtCount, fmtPct, plural } from './format.js';

function scale(domainMin, domainMax, rangeMin, rangeMax) {
  const span = domainMax - domainMin || 1;
  const f = (v) => rangeMin + ((v - domainMin) / span) * (rangeMax - rangeMin);
  f.domain = [domainMin, domainMax];
  return f;
}

/** About `count` round tick values covering [min, max]. */
function niceTicks(min, max, count = 4) {
  if (min === max) max = min + 1;
  const raw = (max - min) / count;
  const magnitude = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * magnitude).find((m) => m >= raw) || raw;
  const ticks = [];
  for (let v = Math.ceil(min / step - 1e-9) * step; v <= max + step * 1e-9; v += step) ticks.push(Number(v.toFixed(10)));
  // The top tick must cover the largest value, or the line would leave its panel.
  if (!ticks.length || ticks[ticks.length - 1] < max - step * 1e-9) ticks.push(Number(((ticks.length ? ticks[ticks.length - 1] : min) + step).toFixed(10)));
  return ticks;
}

function compactNumber(v) {
  const abs = Math.abs(v);
  if (abs >= 1e9) return `${+(v / 1e9).toFixed(1)}G`;
  if (abs >= 1e6) return `${+(v / 1e6).toFixed(1)}M`;
  if (abs >= 1e3) return `${+(v / 1e3).toFixed(1)}k`;
  return String(+v.toFixed(2));
}

function timeTickLabel(unixSeconds, spanSeconds) {
  const d = new Date(unixSeconds * 1000);
  if (spanSeconds > 2 * 86400) return d.toLocaleDateString(undefined, { month: 'short', day: 'numeric' });
  if (spanSeconds < 600) return d.toLocaleTimeString(undefined, { hour: '2-digit', minute: '2-digit', second: '2-digit' });
  return d.toLocaleTimeString(undefined, { hour: '2-digit', minute: '2-digit' });
}

/** Horizontal grid lines with labels on the left. */
function yAxis(g, y, ticks, x0, x1, format) {
  for (const t of ticks) {
    g.append(s('line', { x1: x0, x2: x1, y1: y(t), y2: y(t), class: 'grid-line' }));
    g.append(s('text', { x: x0 - 6, y: y(t), class: 'tick-label', 'text-anchor': 'end', 'dominant-baseline': 'middle' }, format(t)));
  }
}

function polyline(points, className) {
  return s('polyline', { points: points.map(([x, y]) => `${x.toFixed(1)},${y.toFixed(1)}`).join(' '), class: className, fill: 'none' });
}

function chartMessage(svg, width, height, text) {
  svg.append(s('text', { x: width / 2, y: height / 2, class: 'chart-message', 'text-anchor': 'middle' }, text));
}

/**
 * Growth: nodes, stored views and categories over time, one panel each with its own y axis (their
 * scales differ by orders of magnitude), sharing the time axis. Returns the number of points drawn.
 */
export function renderGrowthChart(svg, points) {
  clear(svg);
  const width = 640;
  const height = 300;
  const left = 56;
  const right = 16;
  const top = 6;
  const bottom = 28;
  svg.append(s('title', null, 'Growth over time'));
  const series = [
    { key: 'nodes', label: 'Nodes', cls: 'series-1' },
    { key: 'stored_views', label: 'Stored views', cls: 'series-2' },
    { key: 'classes', label: 'Categories', cls: 'series-3' },
  ];
  if (points.length < 2) {
    chartMessage(svg, width, height, points.length ? 'One point so far; growth shows from the second.' : 'No history yet.');
    return points.length;
  }
  const t0 = points[0].at;
  const t1 = points[points.length - 1].at;
  const x = scale(t0, t1, left, width - right);
  const panelGap = 22;
  const panelHeight = (height - top - bottom - panelGap * (series.length - 1)) / series.length;
  const labelBand = 14;
  series.forEach((serie, index) => {
    const py0 = top + index * (panelHeight + panelGap);
    const values = points.map((p) => p[serie.key] || 0);
    const max = Math.max(1, ...values);
    const ticks = niceTicks(0, max, 2);
    const y = scale(0, ticks[ticks.length - 1], py0 + panelHeight, py0 + labelBand);
    const g = s('g', { class: 'panel' });
    yAxis(g, y, ticks, left, width - right, compactNumber);
    // Counts change in steps: each value holds until the next point.
    const line = [];
    points.forEach((p, i) => {
      const value = y(p[serie.key] || 0);
      if (i > 0) line.push([x(p.at), line[line.length - 1][1]]);
      line.push([x(p.at), value]);
    });
    const area = s('path', {
      d: `M${line[0][0]},${y(0)} ${line.map(([a, b]) => `L${a.toFixed(1)},${b.toFixed(1)}`).join(' ')} L${line[line.length - 1][0]},${y(0)} Z`,
      class: `area ${serie.cls}`,
    });
    g.append(area, polyline(line, `line ${serie.cls}`));
    const last = points[points.length - 1][serie.key] || 0;
    g.append(s('text', { x: left, y: py0 + 4, class: `series-label ${serie.cls}`, 'dominant-baseline': 'middle' }, `${serie.label}: ${fmtCount(last)}`));
    svg.append(g);
  });
  const ticks = niceTicks(t0, t1, 5).filter((t) => t >= t0 && t <= t1);
  const axisY = height - bottom;
  svg.append(s('line', { x1: left, x2: width - right, y1: axisY, y2: axisY, class: 'axis-line' }));
  for (const t of ticks) {
    svg.append(s('line', { x1: x(t), x2: x(t), y1: axisY, y2: axisY + 4, class: 'axis-line' }));
    svg.append(s('text', { x: x(t), y: axisY + 16, class: 'tick-label', 'text-anchor': 'middle' }, timeTickLabel(t, t1 - t0)));
  }
  return points.length;
}

/** Reliability diagram: accuracy per confidence bin as bars, mean confidence as a dot, the diagonal as ideal. */
export function renderReliability(svg, calibration) {
  clear(svg);
  const width = 360;
  const height = 300;
  const left = 44;
  const right = 12;
  const top = 14;
  const bottom = 40;
  svg.append(s('title', null, 'Reliability diagram'));
  const x = scale(0, 1, left, width - right);
  const y = scale(0, 1, height - bottom, top);
  const ticks = [0, 0.25, 0.5, 0.75, 1];
  const g = s('g');
  yAxis(g, y, ticks, left, width - right, (t) => `${Math.round(t * 100)}%`);
  for (const t of ticks) {
    g.append(s('text', { x: x(t), y: height - bottom + 14, class: 'tick-label', 'text-anchor': 'middle' }, `${Math.round(t * 100)}%`));
  }
  g.append(s('text', { x: (left + width - right) / 2, y: height - 6, class: 'axis-title', 'text-anchor': 'middle' }, 'Confidence'));
  g.append(s('text', { x: 12, y: (top + height - bottom) / 2, class: 'axis-title', 'text-anchor': 'middle', transform: `rotate(-90 12 ${(top + height - bottom) / 2})` }, 'Accuracy'));
  svg.append(g);
  const bins = (calibration && calibration.bins) || [];
  const total = bins.reduce((sum, b) => sum + b.count, 0);
  for (const bin of bins) {
    if (!bin.count) continue;
    const x0 = x(bin.lower) + 1.5;
    const x1 = x(bin.upper) - 1.5;
    const bar = s('rect', { x: x0, y: y(bin.accuracy), width: Math.max(1, x1 - x0), height: Math.max(0.5, y(0) - y(bin.accuracy)), class: 'bin-bar' },
      s('title', null, `${Math.round(bin.lower * 100)}–${Math.round(bin.upper * 100)}%: accuracy ${fmtPct(bin.accuracy)}, mean confidence ${fmtPct(bin.mean_confidence)}, ${plural(bin.count, 'answer')}`));
    svg.append(bar);
    // The gap between what the bin claimed (mean confidence) and what it achieved (accuracy).
    const hi = Math.max(bin.accuracy, bin.mean_confidence);
    const lo = Math.min(bin.accuracy, bin.mean_confidence);
    if (hi - lo > 0.005) {
      svg.append(s('rect', { x: x0, y: y(hi), width: Math.max(1, x1 - x0), height: y(lo) - y(hi), class: bin.mean_confidence > bin.accuracy ? 'bin-gap over' : 'bin-gap under' }));
    }
    svg.append(s('text', { x: (x0 + x1) / 2, y: y(bin.accuracy) - 4, class: 'bin-count', 'text-anchor': 'middle' }, compactNumber(bin.count)));
  }
  svg.append(s('line', { x1: x(0), y1: y(0), x2: x(1), y2: y(1), class: 'diagonal' }));
  if (!total) svg.append(s('text', { x: (left + width - right) / 2, y: top + 40, class: 'chart-message', 'text-anchor': 'middle' }, 'No evidence yet'));
}

/** Teaching curve: each arrival's margin (dots: recognised or not), coverage after training, the margin threshold. */
export function drawTeachCurve(svg, status) {
  clear(svg);
  const width = 640;
  const height = 240;
  const left = 44;
  const right = 92;
  const top = 28;
  const bottom = 36;
  svg.append(s('title', null, 'Teaching curve'));
  const points = (status && status.curve) || [];
  if (!points.length) {
    chartMessage(svg, width / 2, height / 2, status ? 'No views yet: the curve starts with the first.' : 'Open or watch a session to see its curve.');
    return;
  }
  const n = points.length;
  const x = scale(1, Math.max(2, n), left + 8, width - right - 8);
  const minMargin = Math.min(0, ...points.map((p) => p.arrival_margin));
  const yMin = Math.max(-1, Math.floor(minMargin * 4) / 4);
  const y = scale(yMin, 1, height - bottom, top);
  const ticks = niceTicks(yMin, 1, 4);
  const g = s('g');
  yAxis(g, y, ticks, left, width - right, (t) => t.toFixed(2));
  const xt = niceTicks(1, Math.max(2, n), Math.min(8, n)).filter((t) => Number.isInteger(t) && t >= 1 && t <= Math.max(2, n));
  for (const t of xt) g.append(s('text', { x: x(t), y: height - bottom + 14, class: 'tick-label', 'text-anchor': 'middle' }, String(t)));
  g.append(s('text', { x: (left + width - right) / 2, y: height - 4, class: 'axis-title', 'text-anchor': 'middle' }, 'Views captured'));
  svg.append(g);
  const margin = status.policy && typeof status.policy.margin === 'number' ? status.policy.margin : null;
  if (margin !== null) {
    svg.append(s('line', { x1: left, x2: width - right, y1: y(margin), y2: y(margin), class: 'threshold' }));
    svg.append(s('text', { x: width - right + 6, y: y(margin), class: 'tick-label threshold-label', 'dominant-baseline': 'middle' }, `needed ${margin.toFixed(2)}`));
  }
  svg.append(polyline(points.map((p) => [x(p.captured), y(p.covered)]), 'line series-2'));
  svg.append(polyline(points.map((p) => [x(p.captured), y(p.arrival_margin)]), 'line series-1'));
  for (const p of points) {
    svg.append(s('circle', { cx: x(p.captured), cy: y(p.arrival_margin), r: 3.5, class: p.recognised ? 'dot recognised' : 'dot missed' },
      s('title', null, `view ${p.captured}: margin ${p.arrival_margin.toFixed(3)} (${p.recognised ? 'recognised' : 'not recognised'}), ${fmtCount(p.selected)} selected, ${fmtPct(p.covered)} covered`)));
  }
  // Legend
  const legend = s('g', { class: 'legend', transform: `translate(${left} 8)` });
  legend.append(s('line', { x1: 0, x2: 16, y1: 0, y2: 0, class: 'line series-1' }), s('text', { x: 20, y: 0, 'dominant-baseline': 'middle', class: 'legend-label' }, 'arrival margin'));
  legend.append(s('line', { x1: 120, x2: 136, y1: 0, y2: 0, class: 'line series-2' }), s('text', { x: 140, y: 0, 'dominant-baseline': 'middle', class: 'legend-label' }, 'captured views covered'));
  svg.append(legend);
}
