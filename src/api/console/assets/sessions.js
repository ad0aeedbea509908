// Sessions (tutor+): robots looking again at an object they are unsure of, with their fused beliefs, to see
// why one keeps looking. Read only; the ages are redrawn from the data in hand rather than fetched again.

import { clear, h, s } from './dom.js';
import { fmtAge, fmtCount, fmtLocalTime, fmtPct, labelText, nowSeconds, plural, viewpointText } from './format.js';
import { showError } from './notices.js';
import { api } from './api.js';
import { coalesced } from './timing.js';
import { loadingNote, pageHeader } from './widgets.js';

export function mountSessions(main, ctx) {
  const table = h('table', { id: 'observation-sessions', class: 'data-table' });
  const empty = h('p', { id: 'sessions-empty', class: 'empty', hidden: true, text: 'No open observation sessions.' });
  const count = h('p', { class: 'muted', 'aria-live': 'polite' });
  main.append(
    pageHeader('Sessions', 'Robots looking again at an object they are unsure of: what each has seen so far and where it should look next.'),
    count, empty, h('section', { class: 'card' }, h('div', { class: 'table-wrap' }, table)));
  let sessions = [];
  let showAge = false;
  let fetchedAt = nowSeconds();
  const loading = loadingNote('Loading open sessions…');
  count.after(loading);
  table.closest('section').hidden = true;

  function render() {
    clear(table);
    // The age column appears once the server says when sessions were opened.
    showAge = sessions.some((obs) => openedAt(obs) || obs.age_seconds !== undefined);
    empty.hidden = sessions.length > 0;
    table.closest('section').hidden = sessions.length === 0;
    count.textContent = sessions.length ? `${plural(sessions.length, 'open session')}.` : '';
    table.append(h('caption', { class: 'visually-hidden', text: 'Open observation sessions' }));
    table.append(h('thead', null, h('tr', null,
      h('th', { scope: 'col', text: 'Session' }),
      h('th', { scope: 'col', text: 'Opened by' }),
      h('th', { scope: 'col', class: 'num', text: 'Views' }),
      h('th', { scope: 'col', text: 'Fused belief' }),
      h('th', { scope: 'col', text: 'Verdict' }),
      h('th', { scope: 'col', text: 'Advised next view' }),
      showAge ? h('th', { scope: 'col', class: 'num', text: 'Age' }) : null)));
    const body = h('tbody');
    for (const obs of sessions) body.append(sessionRow(obs));
    table.append(body);
  }

  function sessionRow(obs) {
    const belief = h('ol', { class: 'belief' });
    for (const [category, p] of (obs.categories || []).slice(0, 3)) {
      belief.append(h('li', null, h('span', { class: 'belief-label', text: category }), accuracyBarPlain(p), h('span', { class: 'belief-pct', text: fmtPct(p) })));
    }
    if (!(obs.categories || []).length) belief.append(h('li', { class: 'muted', text: 'no views yet' }));
    const verdict = [];
    if (obs.unknown) verdict.push(h('span', { class: 'tag warn', text: 'unknown' }));
    else if (obs.new_instance) verdict.push(h('span', { class: 'tag info', text: 'new instance' }));
    else if (obs.instance) verdict.push(h('span', { class: 'tag', text: labelText(obs.category, obs.instance) }));
    verdict.push(obs.done
      ? h('span', { class: 'tag yes', text: `done${obs.stop_reason ? `: ${obs.stop_reason.replace(/_/g, ' ')}` : ''}` })
      : h('span', { class: 'tag no', text: 'looking' }));
    const opened = openedAt(obs);
    const age = opened ? fmtAge(nowSeconds() - opened) : (obs.age_seconds !== undefined ? fmtAge(obs.age_seconds + (nowSeconds() - fetchedAt)) : '—');
    const id = obs.id || '';
    return h('tr', { dataset: { id } },
      h('td', null, h('code', { title: id, text: id.slice(0, 8) || '—' })),
      h('td', { text: obs.actor || obs.opened_by || '—' }),
      h('td', { class: 'num', text: fmtCount(obs.views) }),
      h('td', null, belief),
      h('td', { class: 'verdict' }, verdict),
      h('td', { text: obs.next_view ? viewpointText(obs.next_view) : (obs.done ? 'none: enough evidence' : 'any (no viewpoints given)') }),
      showAge ? h('td', { class: 'num', title: opened ? fmtLocalTime(opened) : '', text: age }) : null);
  }

  async function load() {
    const body = await api('/v1/observe');
    if (!ctx.alive()) return;
    sessions = ((body && body.sessions) || []).slice().sort((a, b) => (openedAt(b) || 0) - (openedAt(a) || 0));
    fetchedAt = nowSeconds();
    render();
  }

  const refresh = coalesced(load, 500);
  load().catch((error) => {
    if (!ctx.alive()) return;
    showError(error);
    empty.hidden = false;
    empty.textContent = 'The observation sessions could not be loaded.';
  }).finally(() => {
    loading.remove();
    ctx.loaded();
  });

  // Ages move on their own; redraw them (from data in hand) every few seconds.
  const ticker = setInterval(() => {
    if (ctx.alive() && sessions.length) render();
  }, 5000);

  return {
    onChange(moved) {
      if (moved.observation || moved.network) refresh();
    },
    unmount() {
      clearInterval(ticker);
    },
  };
}

function openedAt(obs) {
  return obs.opened_at || obs.created_at || obs.started_at || null;
}

function accuracyBarPlain(fraction) {
  return s('svg', { class: 'mini-bar', viewBox: '0 0 60 8', width: 60, height: 8, 'aria-hidden': 'true' },
    s('rect', { x: 0, y: 0, width: 60, height: 8, rx: 2, class: 'mini-bar-track' }),
    s('rect', { x: 0, y: 0, width: Math.max(1, 60 * fraction), height: 8, rx: 2, class: 'mini-bar-fill info' }));
}
