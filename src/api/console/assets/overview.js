// Overview (operator): what the fleet has learned, how well it answers and who changed it. The figures
// follow the stats events the server pushes; the history and the knowledge behind the accuracy table are
// fetched again only when the network itself moved, since they are the expensive part.

import { clear, h, s } from './dom.js';
import { accuracyText, fmtBytes, fmtCount, fmtLocalTime, nowSeconds, plural, timeElement } from './format.js';
import { showError } from './notices.js';
import { live } from './state.js';
import { api } from './api.js';
import { coalesced } from './timing.js';
import { accuracyBar, pageHeader, renderCounters } from './widgets.js';
import { renderGrowthChart, renderReliability } from './charts.js';

export function mountOverview(main, ctx) {
  const state = { stats: null, history: [], knowledge: null };

  const figures = h('section', { class: 'figures', 'aria-label': 'Current figures' });
  const growthSvg = s('svg', { id: 'growth-chart', class: 'chart', viewBox: '0 0 640 300', role: 'img', 'aria-label': 'Growth over time: nodes, stored views and categories' });
  const reliabilitySvg = s('svg', { id: 'reliability-diagram', class: 'chart', viewBox: '0 0 360 300', role: 'img', 'aria-label': 'Reliability diagram: accuracy against confidence' });
  const ece = h('span', { id: 'calibration-ece', text: '—' });
  const calibrationNote = h('p', { class: 'muted small' });
  const accuracyTable = h('table', { id: 'class-accuracy', class: 'data-table' });
  const counters = h('dl', { id: 'learner-counters', class: 'counter-list' });
  const sessionsBox = h('dl', { id: 'overview-sessions', class: 'counter-list' });
  const mutations = h('ol', { id: 'recent-mutations', class: 'mutation-list' });
  const growthNote = h('p', { class: 'muted small' });
  const actors = h('p', { class: 'actor-list muted small', 'aria-label': 'Changes per actor' });

  main.append(
    pageHeader('Overview', 'What the fleet has learned, how well it answers, and who changed it.'),
    figures,
    h('div', { class: 'grid two-one' },
      h('section', { class: 'card' }, h('h2', { text: 'Growth' }), growthSvg, growthNote),
      h('section', { class: 'card' },
        h('h2', null, 'Calibration ', h('span', { class: 'pill' }, 'ECE ', ece)),
        reliabilitySvg, calibrationNote)),
    h('div', { class: 'grid two-one' },
      h('section', { class: 'card' }, h('h2', { text: 'Accuracy by category' }),
        h('div', { class: 'table-wrap' }, accuracyTable)),
      h('div', { class: 'stack' },
        h('section', { class: 'card' }, h('h2', { text: 'Learner' }), counters),
        h('section', { class: 'card' }, h('h2', { text: 'Open sessions' }), sessionsBox))),
    h('section', { class: 'card' }, h('h2', { text: 'Recent changes' }), actors, mutations),
  );

  function renderStats() {
    const st = state.stats;
    if (!st) return;
    renderFigures(figures, st);
    renderReliability(reliabilitySvg, st.calibration);
    ece.textContent = st.calibration ? st.calibration.ece.toFixed(3) : '—';
    const cal = st.calibration || {};
    calibrationNote.textContent = cal.evidence
      ? `Bars: accuracy per confidence bin, with its count; shaded: the gap to the bin's mean confidence; dashed: perfect calibration. ${plural(cal.evidence, 'answer')} with known truth (${plural(cal.mistakes, 'mistake')}); temperature ${Number(cal.temperature).toFixed(3)} from ${cal.temperature_source}.`
      : 'No evidence yet: calibration is measured on corrections, labelled unknowns and teaching.';
    renderCounters(counters, st.learner, [
      ['inserted', 'Nodes inserted'], ['updated', 'Nodes updated'], ['conflicts', 'Conflicts'],
      ['splits', 'Splits'], ['noise_removed', 'Noise removed'], ['metric_refreshes', 'Metric refreshes'],
    ]);
    renderCounters(sessionsBox, st.sessions, [['teaching', 'Teaching'], ['observation', 'Observation']]);
    if (st.sessions) {
      sessionsBox.append(h('div', null, h('dt', { text: 'Session memory' }),
        h('dd', { text: `${fmtBytes(st.sessions.memory_bytes)} of ${fmtBytes(st.sessions.memory_budget_bytes)}` })));
    }
    renderMutations(mutations, (st.mutations && st.mutations.recent) || []);
    clear(actors);
    const perActor = Object.entries((st.mutations && st.mutations.per_actor) || {}).sort((a, b) => b[1] - a[1]);
    if (perActor.length) {
      actors.append('By actor: ');
      for (const [actor, n] of perActor) actors.append(h('span', { class: 'pill', text: `${actor} ${fmtCount(n)}` }), ' ');
    }
    renderAccuracy();
    renderGrowth();
  }

  function renderAccuracy() {
    renderClassAccuracy(accuracyTable, state.stats, state.knowledge);
  }

  function renderGrowth() {
    const points = state.history.slice();
    // The history is sampled; the live figures end the line so the chart agrees with the numbers above it.
    const st = state.stats;
    const last = points[points.length - 1];
    if (st && (!last || last.at < nowSeconds() - 1) && (!last || last.nodes !== st.nodes || last.stored_views !== st.stored_views || last.classes !== st.classes)) {
      points.push({ at: Math.floor(nowSeconds()), nodes: st.nodes, stored_views: st.stored_views, classes: st.classes });
    }
    const count = renderGrowthChart(growthSvg, points);
    growthNote.textContent = count < 2
      ? 'History builds up as the service runs; the chart fills in once there are two points.'
      : `${plural(count, 'point')} since ${fmtLocalTime(points[0].at)}.`;
  }

  async function loadStats() {
    state.stats = await api('/v1/stats');
    if (ctx.alive()) renderStats();
  }

  async function loadHistory() {
    const since = Math.floor(nowSeconds() - 7 * 86400);
    const body = await api(`/v1/stats/history?since=${since}`);
    state.history = (body && body.points) || [];
    if (ctx.alive()) renderGrowth();
  }

  async function loadKnowledge() {
    state.knowledge = await api('/v1/knowledge');
    if (ctx.alive()) renderAccuracy();
  }

  // Each source loads on its own, so one refusal or failure leaves the rest of the page working.
  Promise.allSettled([loadStats(), loadHistory(), loadKnowledge()]).then((results) => {
    if (!ctx.alive()) return;
    const failed = results.find((r) => r.status === 'rejected');
    if (failed) showError(failed.reason);
    if (!state.stats) figures.append(h('p', { class: 'empty', text: 'The figures could not be loaded.' }));
    ctx.loaded();
  });

  const refreshSlow = coalesced(async () => {
    await Promise.all([loadHistory(), loadKnowledge()]);
  }, 2000);
  const refreshStats = coalesced(loadStats, 1000);

  return {
    onStats(stats) {
      state.stats = stats;
      if (ctx.alive()) renderStats();
    },
    onChange(moved) {
      if (moved.network) refreshSlow();
      // Without stats events (older server) the figures still follow changes.
      if (!live.lastStats) refreshStats();
    },
  };
}

function renderFigures(container, st) {
  clear(container);
  const figure = (id, label, raw, pretty, note) => h('div', { class: 'figure' },
    h('div', { class: 'figure-label', text: label }),
    pretty !== undefined
      ? [h('div', { class: 'figure-value', text: pretty }), h('div', { class: 'figure-note' }, h('span', { id, text: raw }), ` ${note}`)]
      : [h('div', { class: 'figure-value' }, h('span', { id, text: raw })), note ? h('div', { class: 'figure-note', text: note }) : null]);
  container.append(
    figure('overview-classes', 'Categories', String(st.classes)),
    figure('overview-labels', 'Labels', String(st.labels), undefined, 'instances or categories'),
    figure('overview-nodes', 'Nodes', String(st.nodes), undefined, `${plural(st.edges, 'edge')}`),
    figure('overview-views', 'Stored views', String(st.stored_views), undefined, `${plural(st.inputs_learned, 'input')} learned`),
    figure('overview-view-bytes', 'View storage', String(st.view_bytes), fmtBytes(st.view_bytes), 'bytes'),
    figure('overview-disk-bytes', 'On disk', String(st.bytes_on_disk), fmtBytes(st.bytes_on_disk),
      st.storage ? `bytes; ${fmtBytes(st.storage.reclaimable_bytes)} reclaimable` : 'bytes'),
    figure('overview-unknowns', 'Unknown queue', `${st.unknowns.queued}/${st.unknowns.capacity}`, undefined,
      st.accuracy ? `${fmtCount(st.accuracy.unknowns_labelled)} labelled, ${fmtCount(st.accuracy.unknowns_dismissed)} dismissed` : ''),
    figure('overview-classifications', 'Classifications', String(st.accuracy ? st.accuracy.classifications : 0), undefined,
      st.accuracy ? `${plural(st.accuracy.corrections, 'correction')}` : ''),
  );
}

function renderMutations(list, recent) {
  clear(list);
  if (!recent.length) {
    list.append(h('li', { class: 'empty', text: 'No changes recorded yet.' }));
    return;
  }
  for (const entry of recent) {
    const target = entry.target.length > 120 ? `${entry.target.slice(0, 117)}…` : entry.target;
    list.append(h('li', { class: 'mutation' },
      h('span', { class: 'mutation-time' }, timeElement(entry.at, true)),
      h('span', { class: 'mutation-actor', text: entry.actor }),
      h('span', { class: 'mutation-op', text: entry.operation.replace(/_/g, ' ') }),
      h('span', { class: 'mutation-target', title: entry.target, text: summariseTarget(target) })));
  }
}

/** Bulk learning lists one label per example ("cup/cup1,cup/cup1,..."): say it once with a count. */
function summariseTarget(target) {
  const parts = target.split(',');
  if (parts.length > 1 && parts.every((p) => p === parts[0])) return `${parts[0]} ×${parts.length}`;
  return target;
}

function renderClassAccuracy(table, stats, knowledge) {
  clear(table);
  const categories = new Map();
  const entry = (name) => {
    if (!categories.has(name)) categories.set(name, { category: name, corrected_to: 0, mistaken_for: 0, held_out: null, nodes: null });
    return categories.get(name);
  };
  for (const c of (knowledge && knowledge.categories) || []) {
    const e = entry(c.category);
    e.held_out = c.held_out;
    e.nodes = c.nodes;
    e.corrected_to = c.corrected_to || 0;
    e.mistaken_for = c.mistaken_for || 0;
  }
  // Corrections naming a category that was forgotten since are still worth seeing.
  const acc = stats && stats.accuracy;
  if (acc) {
    for (const [name, n] of Object.entries(acc.corrected_to || {})) entry(name).corrected_to = Math.max(entry(name).corrected_to, n);
    for (const [name, n] of Object.entries(acc.mistaken_for || {})) entry(name).mistaken_for = Math.max(entry(name).mistaken_for, n);
  }
  table.append(h('caption', { class: 'visually-hidden', text: 'Corrections and held-out accuracy per category' }));
  table.append(h('thead', null, h('tr', null,
    h('th', { scope: 'col', text: 'Category' }),
    h('th', { scope: 'col', class: 'num', text: 'Corrected to', title: 'Corrections whose right answer was this category (it was missed)' }),
    h('th', { scope: 'col', class: 'num', text: 'Mistaken for', title: 'Corrections where the robot had answered this category' }),
    h('th', { scope: 'col', text: 'Held-out accuracy' }))));
  const body = h('tbody');
  const rows = Array.from(categories.values()).sort((a, b) => a.category.localeCompare(b.category));
  if (!rows.length) {
    body.append(h('tr', null, h('td', { colspan: 4, class: 'empty', text: 'Nothing learned yet.' })));
  }
  for (const row of rows) {
    const fraction = row.held_out && row.held_out.samples ? row.held_out.correct / row.held_out.samples : null;
    body.append(h('tr', { dataset: { category: row.category } },
      h('th', { scope: 'row', text: row.category }),
      h('td', { class: 'num', text: fmtCount(row.corrected_to) }),
      h('td', { class: 'num', text: fmtCount(row.mistaken_for) }),
      h('td', null, accuracyBar(fraction, accuracyText(row.held_out)))));
  }
  table.append(body);
}
