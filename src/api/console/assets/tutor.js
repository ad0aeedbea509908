// Ask the tutor (tutor+): the unknown queue as a grid, triaged from the keyboard, because triage is many
// small decisions in a row. New cards are merged in without moving the others, so a live update never takes
// the focus from the card being labelled.

import { $, $$, clear, h } from './dom.js';
import { fmtAgo, fmtCount, fmtLocalTime, fmtPct, labelText, plural } from './format.js';
import { announce, clearError, showError } from './notices.js';
import { api } from './api.js';
import { coalesced } from './timing.js';
import { authImage, forgetImage } from './images.js';
import { loadingNote, pageHeader } from './widgets.js';

const UNKNOWN_PAGE = 200;

export function mountTutor(main, ctx) {
  const state = {
    unknowns: new Map(), // id -> entry
    total: 0,
    capacity: 0,
    nextCursor: null,
    labels: [],
  };
  const order = h('select', { id: 'unknown-order' },
    h('option', { value: 'newest', text: 'newest' }),
    h('option', { value: 'informative', text: 'informative' }));
  order.value = sessionStorage.getItem('lore.unknownOrder') || 'newest';
  const count = h('p', { class: 'muted', id: 'unknown-count', 'aria-live': 'polite' });
  const grid = h('ul', { id: 'unknown-grid', class: 'unknown-grid', 'aria-label': 'Unknowns waiting for a label' });
  const empty = h('p', { id: 'unknown-empty', class: 'empty', hidden: true, text: 'Nothing waits for a tutor.' });
  const more = h('button', { type: 'button', class: 'button', hidden: true, text: 'Load older unknowns' });
  const datalist = h('datalist', { id: 'known-labels' });

  main.append(
    pageHeader('Ask the tutor', 'Crops the robots could not place. Name them and the fleet learns them at once.',
      h('div', { class: 'field-inline' }, h('label', { for: 'unknown-order', text: 'Order' }), order)),
    shortcutHelp(),
    count, empty, grid, h('div', { class: 'more-row' }, more), datalist);
  const loading = loadingNote('Loading the unknown queue…');
  grid.before(loading);

  order.addEventListener('change', () => {
    sessionStorage.setItem('lore.unknownOrder', order.value);
    const focusedId = focusedCardId();
    const cards = sortedEntries().map((e) => cardFor(e.id)).filter(Boolean);
    for (const card of cards) grid.append(card);
    if (focusedId !== null) focusCard(cardFor(focusedId));
  });
  more.addEventListener('click', () => loadOlder().catch((error) => showError(error)));

  function compare(a, b) {
    if (order.value === 'informative') {
      // Most informative first: the most novel; then the least confident; then the most often seen.
      const novelty = (e) => (e.prediction.novelty === undefined || e.prediction.novelty === null ? Infinity : e.prediction.novelty);
      const na = novelty(a);
      const nb = novelty(b);
      if (na !== nb) return nb - na;
      const ca = topConfidence(a);
      const cb = topConfidence(b);
      if (ca !== cb) return ca - cb;
      if (a.seen !== b.seen) return b.seen - a.seen;
    }
    if (a.created_at !== b.created_at) return b.created_at - a.created_at;
    return b.id - a.id;
  }

  function sortedEntries() {
    return Array.from(state.unknowns.values()).sort(compare);
  }

  function cardFor(id) {
    return $$('li.unknown', grid).find((li) => li.dataset.id === String(id)) || null;
  }

  function cards() {
    return $$('li.unknown', grid);
  }

  function focusedCardId() {
    const card = document.activeElement && document.activeElement.closest && document.activeElement.closest('li.unknown');
    return card ? Number(card.dataset.id) : null;
  }

  function focusCard(card) {
    if (!card) return;
    card.focus();
    card.scrollIntoView({ block: 'nearest' });
  }

  function unknownCard(entry) {
    const id = entry.id;
    const input = h('input', {
      class: 'label-input', type: 'text', list: 'known-labels', 'aria-label': `Label for unknown ${id}`,
      placeholder: 'category[/instance]', autocomplete: 'off', spellcheck: false,
    });
    const guesses = h('ol', { class: 'guesses', 'aria-label': 'The learner\'s guesses' });
    const top = (entry.prediction.top_k || []).slice(0, 3);
    top.forEach((guess, index) => {
      const label = labelText(guess.category, guess.instance);
      guesses.append(h('li', null, h('button', {
        type: 'button', class: 'guess', dataset: { label }, title: `Take guess ${index + 1} (key ${index + 1})`,
        onclick: () => {
          input.value = label;
          input.focus();
        },
      }, h('span', { class: 'guess-label', text: label }), ' ', h('span', { class: 'guess-pct', text: fmtPct(guess.confidence) }))));
    });
    if (!top.length) guesses.append(h('li', { class: 'muted small', text: 'No guesses: nothing was learned yet.' }));
    const form = h('form', { class: 'label-form' },
      input,
      h('div', { class: 'card-actions' },
        h('button', { type: 'submit', class: 'button primary small label-submit', text: 'Label' }),
        h('button', { type: 'button', class: 'button quiet small dismiss', text: 'Dismiss', onclick: () => dismiss(id) })));
    form.addEventListener('submit', (event) => {
      event.preventDefault();
      label(id, input.value);
    });
    const source = entry.source && entry.source.kind === 'observation'
      ? `observation ${String(entry.source.session).slice(0, 8)}, view ${entry.source.view + 1}`
      : 'classify';
    const nearest = entry.prediction.instance ? `nearest: ${labelText(entry.prediction.category, entry.prediction.instance)}` : null;
    return h('li', { class: 'unknown card', dataset: { id: String(id) }, tabindex: '0', 'aria-label': `Unknown ${id}` },
      h('div', { class: 'crop-frame' }, authImage(entry.crop || `/v1/unknowns/${id}/crop`, `unknown crop ${id}`, 'crop', { lazy: true })),
      h('div', { class: 'unknown-meta' },
        h('span', { class: 'unknown-id', text: `#${id}` }),
        h('span', { text: entry.seen > 1 ? `seen ${entry.seen}×` : 'seen once' }),
        h('span', { title: fmtLocalTime(entry.last_seen), text: fmtAgo(entry.last_seen) })),
      h('p', { class: 'unknown-facts muted small' },
        entry.prediction.novelty !== undefined && entry.prediction.novelty !== null ? `novelty ${entry.prediction.novelty.toFixed(2)} · ` : '',
        `${source}`, nearest ? ` · ${nearest}` : ''),
      guesses, form);
  }

  /** Adds cards for new entries without moving existing ones (moving a node would drop its focus). */
  function mergeCards() {
    const sorted = sortedEntries();
    const existing = new Map(cards().map((card) => [Number(card.dataset.id), card]));
    let next = null;
    for (let index = sorted.length - 1; index >= 0; index -= 1) {
      const entry = sorted[index];
      const card = existing.get(entry.id);
      if (card) {
        next = card;
        continue;
      }
      const fresh = unknownCard(entry);
      grid.insertBefore(fresh, next);
      next = fresh;
    }
    for (const [id, card] of existing) {
      if (!state.unknowns.has(id)) removeCard(card);
    }
    updateCounts();
  }

  function removeCard(card) {
    const wasFocused = card.contains(document.activeElement);
    const all = cards();
    const index = all.indexOf(card);
    forgetImage(`/v1/unknowns/${card.dataset.id}/crop`);
    card.remove();
    if (wasFocused) {
      const rest = cards();
      focusCard(rest[Math.min(index, rest.length - 1)]);
    }
  }

  function updateCounts() {
    const shown = state.unknowns.size;
    empty.hidden = shown > 0;
    count.textContent = shown
      ? `${plural(state.total, 'unknown')} waiting${shown < state.total ? ` (${fmtCount(shown)} shown)` : ''}; the queue holds ${fmtCount(state.capacity)}.`
      : '';
    more.hidden = state.nextCursor === null;
  }

  function takePage(page, replace) {
    if (replace) {
      state.unknowns.clear();
    }
    for (const entry of page.unknowns) state.unknowns.set(entry.id, entry);
    state.total = page.total;
    state.capacity = page.capacity;
    if (replace || state.nextCursor !== null) state.nextCursor = page.next_cursor === undefined ? null : page.next_cursor;
  }

  async function loadFirst() {
    // Reload as many as are shown, so a refresh does not drop older pages the tutor opened.
    const limit = Math.min(500, Math.max(UNKNOWN_PAGE, state.unknowns.size));
    const page = await api(`/v1/unknowns?limit=${limit}`);
    if (!ctx.alive()) return;
    takePage(page, true);
    mergeCards();
  }

  async function loadOlder() {
    if (state.nextCursor === null) return;
    const page = await api(`/v1/unknowns?limit=${UNKNOWN_PAGE}&before=${state.nextCursor}`);
    if (!ctx.alive()) return;
    state.nextCursor = page.next_cursor === undefined ? null : page.next_cursor;
    for (const entry of page.unknowns) state.unknowns.set(entry.id, entry);
    state.total = page.total;
    mergeCards();
  }

  async function loadLabels() {
    const body = await api('/v1/classes');
    if (!ctx.alive()) return;
    const labels = [];
    for (const c of body.classes) {
      labels.push(c.category);
      for (const i of c.instances || []) labels.push(labelText(c.category, i.instance));
    }
    clear(datalist);
    for (const label of labels) datalist.append(h('option', { value: label }));
    state.labels = labels;
  }

  function parseLabel(text) {
    const trimmed = text.trim();
    const slash = trimmed.indexOf('/');
    if (slash < 0) return { category: trimmed };
    const category = trimmed.slice(0, slash).trim();
    const instance = trimmed.slice(slash + 1).trim();
    return instance ? { category, instance } : { category };
  }

  async function label(id, text) {
    const card = cardFor(id);
    const parsed = parseLabel(text);
    if (!parsed.category) {
      showError({ code: 'invalid_label', message: 'Type a label first: a category, or category/instance.' }, `Unknown ${id}`);
      if (card) $('.label-input', card).focus();
      return;
    }
    if (card) card.dataset.busy = 'true';
    try {
      const result = await api(`/v1/unknowns/${id}/label`, { method: 'POST', json: parsed });
      state.unknowns.delete(id);
      state.total = Math.max(0, state.total - 1);
      if (card) removeCard(card);
      updateCounts();
      clearError();
      const learned = result.label ? labelText(result.label.category, result.label.instance) : labelText(parsed.category, parsed.instance);
      announce(`Learned unknown ${id} as ${learned} ${describeLearned(result.learned)}`);
      if (!state.labels.includes(learned)) loadLabels().catch(() => {});
    } catch (error) {
      if (card) delete card.dataset.busy;
      if (error.code === 'unknown_not_found' || error.status === 404) {
        state.unknowns.delete(id);
        if (card) removeCard(card);
        updateCounts();
        announce(`Unknown ${id} was already handled.`);
        return;
      }
      showError(error, `Label unknown ${id}`);
      if (card) $('.label-input', card).focus();
    }
  }

  async function dismiss(id) {
    const card = cardFor(id);
    if (card) card.dataset.busy = 'true';
    try {
      await api(`/v1/unknowns/${id}`, { method: 'DELETE' });
      announce(`Dismissed unknown ${id}.`);
      clearError();
    } catch (error) {
      if (card) delete card.dataset.busy;
      if (!(error.status === 404)) {
        showError(error, `Dismiss unknown ${id}`);
        return;
      }
      announce(`Unknown ${id} was already handled.`);
    }
    state.unknowns.delete(id);
    state.total = Math.max(0, state.total - 1);
    if (card) removeCard(card);
    updateCounts();
  }

  /** The card grid's column count, from where the cards actually are. */
  function columns() {
    const all = cards();
    if (all.length < 2) return 1;
    const top = all[0].offsetTop;
    const n = all.findIndex((card) => card.offsetTop !== top);
    return n < 0 ? all.length : n;
  }

  function onKey(event) {
    if (event.defaultPrevented || event.ctrlKey || event.metaKey || event.altKey) return;
    if ($('#confirm').open) return;
    const target = event.target;
    const inField = target instanceof HTMLInputElement || target instanceof HTMLSelectElement || target instanceof HTMLTextAreaElement;
    const card = target.closest ? target.closest('li.unknown') : null;
    if (inField) {
      if (event.key === 'Escape' && card) {
        event.preventDefault();
        focusCard(card);
      }
      return;
    }
    const all = cards();
    if (event.key === '/') {
      event.preventDefault();
      if (all.length) $('.label-input', all[0]).focus();
      return;
    }
    const index = card ? all.indexOf(card) : -1;
    const move = (delta) => {
      event.preventDefault();
      if (!all.length) return;
      const next = index < 0 ? 0 : Math.max(0, Math.min(all.length - 1, index + delta));
      focusCard(all[next]);
    };
    switch (event.key) {
      case 'j': case 'ArrowRight': move(1); return;
      case 'k': case 'ArrowLeft': move(-1); return;
      case 'ArrowDown': move(columns()); return;
      case 'ArrowUp': move(-columns()); return;
      default: break;
    }
    // The keys below act on the card that holds the focus (the card itself or one of its buttons).
    if (!card) return;
    if (event.key === 'x') {
      event.preventDefault();
      dismiss(Number(card.dataset.id));
    } else if (['1', '2', '3'].includes(event.key)) {
      const guess = $$('button.guess', card)[Number(event.key) - 1];
      if (guess) {
        event.preventDefault();
        guess.click();
      }
    } else if (event.key === 'Enter' && target === card) {
      // On a button Enter presses it; on the card it goes to the card's field.
      event.preventDefault();
      $('.label-input', card).focus();
    }
  }

  document.addEventListener('keydown', onKey);

  Promise.allSettled([loadFirst(), loadLabels()]).then((results) => {
    if (!ctx.alive()) return;
    loading.remove();
    const failed = results.find((r) => r.status === 'rejected');
    if (failed) {
      showError(failed.reason);
      if (results[0].status === 'rejected') {
        empty.hidden = false;
        empty.textContent = 'The unknown queue could not be loaded.';
      }
    }
    ctx.loaded();
  });

  const refresh = coalesced(loadFirst, 500);
  const refreshLabels = coalesced(loadLabels, 2000);

  return {
    onChange(moved) {
      if (moved.unknowns) refresh();
      if (moved.network) refreshLabels();
    },
    unmount() {
      document.removeEventListener('keydown', onKey);
      for (const id of state.unknowns.keys()) forgetImage(`/v1/unknowns/${id}/crop`);
    },
  };
}

function topConfidence(entry) {
  const top = entry.prediction.top_k && entry.prediction.top_k[0];
  return top ? top.confidence : entry.prediction.confidence || 0;
}

function shortcutHelp() {
  const rows = [
    ['j / →', 'next card'], ['k / ←', 'previous card'], ['↓ / ↑', 'card below / above'],
    ['1 2 3', 'take guess 1–3 into the label field'], ['Enter', 'in the field: label; on a card: go to its field'],
    ['x', 'dismiss the focused card'], ['/', 'go to the first label field'], ['Esc', 'from a field back to its card'],
  ];
  return h('details', { class: 'shortcuts' },
    h('summary', { text: 'Keyboard shortcuts' }),
    h('dl', null, rows.map(([keys, what]) => h('div', null, h('dt', null, h('kbd', { text: keys })), h('dd', { text: what })))));
}

function describeLearned(learned) {
  if (!learned) return '';
  const parts = [];
  if (learned.outcome === 'inserted') parts.push('1 node inserted');
  else if (learned.outcome === 'updated') parts.push('1 node updated');
  else if (learned.outcome === 'conflict') parts.push('a conflict with another class');
  else parts.push(learned.outcome);
  if (learned.new_class) parts.push('new category');
  return `(${parts.join(', ')})`;
}
