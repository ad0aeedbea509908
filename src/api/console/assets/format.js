// How numbers, times and labels read on every page, in one place so that a count or an age says the same
// thing wherever it appears. Times are the browser's local time; the server speaks Unix seconds.

import { h } from './dom.js';

const numberFormat = new Intl.NumberFormat();

export function fmtCount(n) {
  return n === undefined || n === null ? '—' : numberFormat.format(n);
}

export function fmtBytes(bytes) {
  if (bytes === undefined || bytes === null) return '—';
  const units = ['B', 'KB', 'MB', 'GB', 'TB'];
  let value = bytes;
  let unit = 0;
  while (value >= 1000 && unit < units.length - 1) {
    value /= 1000;
    unit += 1;
  }
  return `${value >= 100 || unit === 0 ? Math.round(value) : value.toFixed(1)} ${units[unit]}`;
}

export function fmtPct(fraction, digits = 0) {
  if (fraction === undefined || fraction === null || Number.isNaN(fraction)) return '—';
  return `${(fraction * 100).toFixed(digits)}%`;
}

export function plural(n, one, many = `${one}s`) {
  return `${fmtCount(n)} ${n === 1 ? one : many}`;
}

export function fmtLocalTime(unixSeconds) {
  if (!unixSeconds) return '—';
  return new Date(unixSeconds * 1000).toLocaleString(undefined, {
    year: 'numeric', month: 'short', day: 'numeric', hour: '2-digit', minute: '2-digit',
  });
}

export function fmtAge(seconds) {
  if (seconds === undefined || seconds === null || Number.isNaN(seconds)) return '—';
  const s = Math.max(0, Math.round(seconds));
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min ${s % 60} s`;
  if (s < 86400) return `${Math.floor(s / 3600)} h ${Math.floor((s % 3600) / 60)} min`;
  return `${Math.floor(s / 86400)} d ${Math.floor((s % 86400) / 3600)} h`;
}

export function fmtAgo(unixSeconds) {
  if (!unixSeconds) return '';
  const seconds = Date.now() / 1000 - unixSeconds;
  if (seconds < 45) return 'just now';
  return `${fmtAge(seconds).split(' ').slice(0, 2).join(' ')} ago`;
}

/** A <time> element: local time as text, ISO in the attribute, the relative age as tooltip. */
export function timeElement(unixSeconds, compact = false) {
  if (!unixSeconds) return h('span', { class: 'muted', text: 'never' });
  return h('time', {
    datetime: new Date(unixSeconds * 1000).toISOString(),
    title: `${fmtLocalTime(unixSeconds)} (${fmtAgo(unixSeconds)})`,
    text: compact ? fmtCompactTime(unixSeconds) : fmtLocalTime(unixSeconds),
  });
}

/** Today's times without the date; older ones with it. */
function fmtCompactTime(unixSeconds) {
  const d = new Date(unixSeconds * 1000);
  if (d.toDateString() === new Date().toDateString()) {
    return d.toLocaleTimeString(undefined, { hour: '2-digit', minute: '2-digit', second: '2-digit' });
  }
  return d.toLocaleString(undefined, { month: 'short', day: 'numeric', hour: '2-digit', minute: '2-digit' });
}

export function labelText(category, instance) {
  return instance ? `${category}/${instance}` : category;
}

export function accuracyText(heldOut) {
  if (!heldOut || !heldOut.samples) return '—';
  return `${fmtPct(heldOut.correct / heldOut.samples)} of ${fmtCount(heldOut.samples)}`;
}

export const nowSeconds = () => Date.now() / 1000;

export function viewpointText(vp) {
  return `azimuth ${Math.round(vp.azimuth_deg)}°, elevation ${Math.round(vp.elevation_deg)}°`;
}
