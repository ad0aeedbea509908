// Pieces more than one page is built from, so headers, counters and bars look and read the same on each.

import { clear, h, s } from './dom.js';
import { fmtCount } from './format.js';

/** Page header: title, optional subtitle, optional tools on the right. */
export function pageHeader(title, subtitle, ...tools) {
  return h('div', { class: 'page-header' },
    h('div', null, h('h1', { text: title }), subtitle ? h('p', { class: 'muted subtitle', text: subtitle }) : null),
    tools.length ? h('div', { class: 'page-tools' }, tools) : null);
}

export function loadingNote(text = 'Loading…') {
  return h('p', { class: 'loading muted', text });
}

export function renderCounters(dl, values, fields) {
  clear(dl);
  if (!values) return;
  for (const [key, label] of fields) {
    const value = values[key];
    dl.append(h('div', { dataset: { counter: key } }, h('dt', { text: label }), h('dd', { text: typeof value === 'number' ? fmtCount(value) : String(value) })));
  }
}

/** A small horizontal bar with the figure beside it; colour follows the value. */
export function accuracyBar(fraction, text) {
  const wrap = h('span', { class: 'bar-cell' });
  const svg = s('svg', { class: 'mini-bar', viewBox: '0 0 60 8', width: 60, height: 8, 'aria-hidden': 'true' },
    s('rect', { x: 0, y: 0, width: 60, height: 8, rx: 2, class: 'mini-bar-track' }));
  if (fraction !== null && fraction !== undefined) {
    const level = fraction >= 0.9 ? 'good' : fraction >= 0.7 ? 'fair' : 'poor';
    svg.append(s('rect', { x: 0, y: 0, width: Math.max(1, 60 * fraction), height: 8, rx: 2, class: `mini-bar-fill ${level}` }));
  }
  wrap.append(svg, h('span', { text }));
  return wrap;
}
