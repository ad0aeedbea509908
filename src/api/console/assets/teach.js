// Teach (tutor+): a teaching session driven from image files, so an object can be taught from a browser
// without a robot, and every open session (a robot's too) watched live. The page's own session is kept in
// state.js: a tutor may look at another page and come back to it.

import { $, clear, h, s } from './dom.js';
import { fmtCount, fmtPct, labelText, plural, viewpointText } from './format.js';
import { announce, clearError, showError } from './notices.js';
import { teachState } from './state.js';
import { api, seg } from './api.js';
import { coalesced } from './timing.js';
import { pageHeader, renderCounters } from './widgets.js';
import { drawTeachCurve } from './charts.js';

export function mountTeach(main, ctx) {
  const category = h('input', { id: 'teach-category', type: 'text', required: true, autocomplete: 'off', spellcheck: false });
  const instance = h('input', { id: 'teach-instance', type: 'text', autocomplete: 'off', spellcheck: false, 'aria-describedby': 'teach-instance-hint' });
  const openForm = h('form', { id: 'teach-open', class: 'card teach-open' },
    h('h2', { text: 'Open a teaching session' }),
    h('div', { class: 'field-row' },
      h('div', { class: 'field' }, h('label', { for: 'teach-category', text: 'Category' }), category),
      h('div', { class: 'field' },
        h('div', { class: 'label-row' }, h('label', { for: 'teach-instance', text: 'Instance' }), h('span', { id: 'teach-instance-hint', class: 'muted small', text: 'optional' })),
        instance),
      h('button', { type: 'submit', class: 'button primary', text: 'Open session' })));

  const files = h('input', { id: 'teach-files', type: 'file', multiple: true, accept: 'image/png,image/jpeg' });
  const drop = h('div', { id: 'teach-drop', class: 'drop-zone', tabindex: '0', role: 'button', 'aria-describedby': 'teach-drop-help' },
    h('p', { class: 'drop-title', text: 'Drop image files here' }),
    h('p', { id: 'teach-drop-help', class: 'muted small', text: 'RGB crops (.png/.jpg), with depth (_depthcrop.png, -depth.png) and masks (_maskcrop.png, -mask.png) beside them. Views are offered one at a time in name order until the session needs no more.' }));
  const filesBox = h('div', { class: 'teach-files' },
    h('div', { class: 'field' }, h('label', { for: 'teach-files', text: 'Image files' }), files), drop);

  const title = h('h2', { id: 'teach-title', text: 'No session' });
  const stateText = h('p', { id: 'teach-state', class: 'teach-state', 'aria-live': 'polite' });
  const stopReason = h('p', { id: 'teach-stop-reason', class: 'muted' });
  const progress = h('p', { id: 'teach-progress', class: 'muted small', 'aria-live': 'polite' });
  const commit = h('button', { id: 'teach-commit', type: 'button', class: 'button primary', text: 'Commit' });
  const abort = h('button', { id: 'teach-abort', type: 'button', class: 'button danger-quiet', text: 'Abort' });
  const curve = s('svg', { id: 'teach-curve', class: 'chart', viewBox: '0 0 640 240', role: 'img', 'aria-label': 'Teaching curve: arrival margin and coverage per captured view' });
  const viewsTable = h('table', { id: 'teach-views', class: 'data-table' });
  const facts = h('dl', { class: 'counter-list teach-facts' });
  const panel = h('section', { class: 'card teach-panel', 'aria-labelledby': 'teach-title' },
    h('div', { class: 'panel-header' }, h('div', null, title, stateText, stopReason), h('div', { class: 'actions' }, commit, abort)),
    facts, filesBox, progress,
    h('h3', { text: 'Curve' }), curve,
    h('h3', { text: 'Offered views' }), h('div', { class: 'table-wrap tall' }, viewsTable));

  const sessionsList = h('ul', { id: 'teach-sessions', class: 'session-list' });
  const sessionsEmpty = h('p', { class: 'empty small', id: 'teach-sessions-empty', text: 'No open teaching sessions.', hidden: true });

  main.append(
    pageHeader('Teach', 'Teach a new object from as few views as it needs, or watch a robot being taught.'),
    h('div', { class: 'grid teach-layout' },
      h('div', { class: 'stack' }, openForm, panel),
      h('aside', { class: 'card', 'aria-labelledby': 'teach-sessions-title' },
        h('h2', { id: 'teach-sessions-title', text: 'Open sessions' }), sessionsEmpty, sessionsList)));

  openForm.addEventListener('submit', (event) => {
    event.preventDefault();
    openSession();
  });
  files.addEventListener('change', () => {
    offerFiles(Array.from(files.files));
    files.value = '';
  });
  drop.addEventListener('click', () => files.click());
  drop.addEventListener('keydown', (event) => {
    if (event.key === 'Enter' || event.key === ' ') {
      event.preventDefault();
      files.click();
    }
  });
  drop.addEventListener('dragover', (event) => {
    event.preventDefault();
    drop.dataset.over = 'true';
  });
  drop.addEventListener('dragleave', () => delete drop.dataset.over);
  drop.addEventListener('drop', (event) => {
    event.preventDefault();
    delete drop.dataset.over;
    offerFiles(Array.from(event.dataTransfer.files || []));
  });
  commit.addEventListener('click', commitSession);
  abort.addEventListener('click', abortSession);

  function currentId() {
    return teachState.own ? teachState.own.id : teachState.watchedId;
  }

  function renderPanel() {
    const status = teachState.status;
    const own = teachState.own;
    const id = currentId();
    panel.hidden = !id && !status;
    // One session per page at a time: the open form returns once this one is committed or aborted.
    openForm.hidden = Boolean(own && status && isOpen(status));
    filesBox.hidden = !own || !status || !isOpen(status) || !status.capture_more || teachState.busy;
    const open = status && isOpen(status);
    commit.disabled = !open || teachState.busy || !status.selected;
    abort.disabled = !open || teachState.busy;
    if (!status) {
      title.textContent = id ? 'Loading session…' : 'No session';
      stateText.textContent = '';
      stopReason.textContent = '';
      clear(facts);
      drawTeachCurve(curve, null);
      renderViewsTable(viewsTable, [], null);
      return;
    }
    const label = labelText(status.label.category, status.label.instance);
    title.textContent = `${own ? 'Teaching' : 'Watching'} ${label}`;
    stateText.textContent = teachStateText(status);
    stateText.dataset.state = status.state;
    stopReason.textContent = teachStopSentence(status);
    renderCounters(facts, {
      captured: status.captured, selected: status.selected, streak: `${status.streak} of ${status.patience}`,
    }, [['captured', 'Captured'], ['selected', 'Selected'], ['streak', 'Recognised in a row']]);
    if (status.next_view) {
      facts.append(h('div', null, h('dt', { text: 'Next view' }), h('dd', { text: viewpointText(status.next_view) })));
    }
    if (status.interference !== null && status.interference !== undefined) {
      facts.append(h('div', null, h('dt', { text: 'Interference' }), h('dd', { text: fmtPct(status.interference, 1) })));
    }
    drawTeachCurve(curve, status);
    renderViewsTable(viewsTable, status.curve || [], own ? own.offered : null);
  }

  async function openSession() {
    const cat = category.value.trim();
    const inst = instance.value.trim();
    if (!cat) {
      showError({ code: 'invalid_label', message: 'Name a category first.' }, 'Open session');
      category.focus();
      return;
    }
    if (teachState.own && teachState.status && isOpen(teachState.status)) {
      showError({ code: 'conflict', message: 'This page already has an open session: commit or abort it first.' }, 'Open session');
      return;
    }
    try {
      const label = inst ? { category: cat, instance: inst } : { category: cat };
      const status = await api('/v1/teach', { method: 'POST', json: { label } });
      teachState.own = { id: status.id, offered: [] };
      teachState.watchedId = null;
      teachState.status = status;
      clearError();
      announce(`Opened a teaching session for ${labelText(cat, inst || null)}. Add image files.`);
      renderPanel();
      refreshSessions();
      files.focus();
    } catch (error) {
      showError(error, 'Open session');
    }
  }

  async function offerFiles(list) {
    const own = teachState.own;
    if (!own || teachState.busy) return;
    const { views, ignored } = groupViews(list);
    if (!views.length) {
      showError({ code: 'invalid_request', message: 'No RGB image among these files (.png or .jpg, not a depth or mask file).' }, 'Teach');
      return;
    }
    teachState.busy = true;
    renderPanel();
    clearError();
    let offered = 0;
    try {
      for (const view of views) {
        if (teachState.own !== own || !teachState.status || !teachState.status.capture_more || !isOpen(teachState.status)) break;
        progress.textContent = `Offering ${view.name} (${offered + 1} of ${views.length})…`;
        const form = new FormData();
        form.append('rgb', view.rgb, view.rgb.name);
        if (view.depth) form.append('depth', view.depth, view.depth.name);
        if (view.mask) form.append('mask', view.mask, view.mask.name);
        if (view.viewpoint) {
          form.append('azimuth_deg', String(view.viewpoint.azimuth_deg));
          form.append('elevation_deg', String(view.viewpoint.elevation_deg));
        }
        const status = await api(`/v1/teach/${seg(own.id)}/views`, { method: 'POST', form });
        offered += 1;
        own.offered.push({ name: view.name, viewpoint: view.viewpoint });
        if (teachState.own === own) teachState.status = status;
        if (ctx.alive()) {
          renderPanel();
          refreshSessions();
        }
      }
      const left = views.length - offered;
      const notes = [];
      notes.push(`Offered ${plural(offered, 'view')}.`);
      if (left > 0) notes.push(`${plural(left, 'view')} not offered: the session wants no more.`);
      if (ignored.length) notes.push(`Ignored ${plural(ignored.length, 'file')} (${ignored.slice(0, 3).join(', ')}${ignored.length > 3 ? ', …' : ''}).`);
      progress.textContent = notes.join(' ');
      // The banner that said to add files is out of date once the session has stopped asking.
      if (teachState.own === own && teachState.status && !teachState.status.capture_more) {
        announce('The session has what it needs: commit to keep the selected views, or abort.');
      }
    } catch (error) {
      showError(error, 'Offer view');
      progress.textContent = `Stopped after ${plural(offered, 'view')}.`;
    } finally {
      teachState.busy = false;
      if (ctx.alive()) renderPanel();
    }
  }

  async function commitSession() {
    const id = currentId();
    if (!id) return;
    try {
      const done = await api(`/v1/teach/${seg(id)}/commit`, { method: 'POST' });
      const label = labelText(done.label.category, done.label.instance);
      teachState.status = { ...(done.report || teachState.status), state: 'committed', capture_more: false };
      teachState.own = null;
      teachState.watchedId = null;
      clearError();
      announce(`Committed ${plural(done.stored, 'view')} of ${label}`);
      stateText.textContent = 'committed';
      progress.textContent = `${plural(done.stored, 'view')} kept, ${fmtCount(done.discarded)} discarded${done.augmented ? `, ${fmtCount(done.augmented)} augmented copies learned` : ''}.`;
      renderAfterClose();
      refreshSessions();
    } catch (error) {
      showError(error, 'Commit');
    }
  }

  async function abortSession() {
    const id = currentId();
    if (!id) return;
    try {
      const status = await api(`/v1/teach/${seg(id)}`, { method: 'DELETE' });
      teachState.status = status;
      teachState.own = null;
      teachState.watchedId = null;
      clearError();
      announce(`Aborted teaching ${labelText(status.label.category, status.label.instance)}; nothing was learned.`);
      renderAfterClose();
      refreshSessions();
    } catch (error) {
      showError(error, 'Abort');
    }
  }

  /** After commit or abort the last status stays on screen, read only, until another session is opened or watched. */
  function renderAfterClose() {
    renderPanel();
    commit.disabled = true;
    abort.disabled = true;
    filesBox.hidden = true;
  }

  async function watch(id) {
    if (teachState.own && teachState.own.id !== id && teachState.status && isOpen(teachState.status)) {
      announce('Your own session stays open; it is listed under Open sessions.');
    }
    teachState.own = teachState.own && teachState.own.id === id ? teachState.own : null;
    teachState.watchedId = teachState.own ? null : id;
    teachState.status = null;
    progress.textContent = '';
    renderPanel();
    await loadWatched();
    panel.scrollIntoView({ block: 'nearest' });
  }

  async function loadWatched() {
    const id = currentId();
    if (!id || teachState.busy) return;
    try {
      const status = await api(`/v1/teach/${seg(id)}`);
      if (currentId() !== id) return;
      teachState.status = status;
    } catch (error) {
      if (error.status === 404) {
        if (teachState.status) teachState.status = { ...teachState.status, state: 'closed', capture_more: false };
        progress.textContent = 'This session is closed: committed, aborted or expired.';
        teachState.own = null;
        teachState.watchedId = null;
      } else {
        showError(error);
      }
    }
    if (ctx.alive()) renderPanel();
  }

  async function loadSessions() {
    const body = await api('/v1/teach');
    if (!ctx.alive()) return;
    const sessions = (body && body.sessions) || [];
    clear(sessionsList);
    sessionsEmpty.hidden = sessions.length > 0;
    for (const status of sessions) {
      const label = labelText(status.label.category, status.label.instance);
      const mine = teachState.own && teachState.own.id === status.id;
      const watching = currentId() === status.id;
      sessionsList.append(h('li', { class: 'session-item', dataset: { id: status.id, watching: watching ? 'true' : null } },
        h('div', null,
          h('strong', { text: label }), mine ? h('span', { class: 'pill', text: 'yours' }) : null,
          h('p', { class: 'muted small' },
            `${teachStateText(status)} · ${plural(status.captured, 'view')} captured, ${fmtCount(status.selected)} selected`,
            status.actor || status.opened_by ? ` · by ${status.actor || status.opened_by}` : '')),
        h('button', {
          type: 'button', class: 'button small watch', text: 'Watch', title: `Watch the session teaching ${label}`,
          'aria-pressed': watching ? 'true' : 'false', onclick: () => watch(status.id).catch((e) => showError(e)),
        })));
    }
  }

  const refreshSessions = coalesced(async () => {
    await loadSessions();
  }, 500);
  const refreshWatched = coalesced(loadWatched, 500);

  renderPanel();
  const initial = [loadSessions()];
  if (currentId()) initial.push(loadWatched());
  Promise.allSettled(initial).then((results) => {
    if (!ctx.alive()) return;
    const failed = results.find((r) => r.status === 'rejected');
    if (failed) showError(failed.reason);
    ctx.loaded();
  });

  return {
    onChange(moved) {
      if (moved.teaching || moved.network) refreshSessions();
      // While this page offers views it already has the newest status from each answer.
      if (moved.teaching && currentId() && !teachState.busy) refreshWatched();
    },
  };
}

function isOpen(status) {
  return status.state === 'capturing' || status.state === 'training' || status.state === 'plateaued';
}

function teachStateText(status) {
  if (status.state === 'committed') return 'committed';
  if (status.state === 'aborted') return 'aborted';
  if (status.state === 'closed') return 'closed';
  if (status.capture_more) return 'capture more';
  return `stopped: ${status.stop || status.state}`;
}

function teachStopSentence(status) {
  if (status.capture_more || !status.stop) {
    return status.capture_more
      ? `Offer another view. The session stops after ${plural(status.patience, 'view')} in a row recognised with a margin of ${Number(status.policy && status.policy.margin).toFixed(2)}.`
      : '';
  }
  if (status.stop === 'plateau') return `Plateau: ${plural(status.patience, 'arrival')} in a row were recognised with a margin; more views would add little. Commit to learn the ${plural(status.selected, 'selected view')}.`;
  if (status.stop === 'max_views') return 'The most views this session may learn were selected.';
  return String(status.stop);
}

/**
 * Groups files into views by name: `<base>_crop.png`/`<base>.png`/`<base>.jpg` is the colour image, with
 * `<base>_depthcrop.png` or `<base>-depth.png` and `<base>_maskcrop.png` or `<base>-mask.png` beside it
 * (the RGB-D Object Dataset's and ETH-80's names). ETH-80 names also carry the viewpoint.
 */
function groupViews(list) {
  const groups = new Map();
  const ignored = [];
  const group = (base) => {
    if (!groups.has(base)) groups.set(base, { base });
    return groups.get(base);
  };
  for (const file of list) {
    const name = file.name;
    let m;
    if ((m = name.match(/^(.*?)(?:_depthcrop|-depth)\.png$/i))) group(m[1]).depth = file;
    else if ((m = name.match(/^(.*?)(?:_maskcrop|-mask)\.png$/i))) group(m[1]).mask = file;
    else if ((m = name.match(/^(.*?)_crop\.png$/i))) group(m[1]).rgb = file;
    else if ((m = name.match(/^(.*)\.(?:png|jpe?g)$/i))) group(m[1]).rgb = file;
    else ignored.push(name);
  }
  const views = [];
  for (const g of groups.values()) {
    if (!g.rgb) {
      for (const f of [g.depth, g.mask]) if (f) ignored.push(f.name);
      continue;
    }
    const vp = g.base.match(/-(\d{3})-(\d{3})$/);
    views.push({
      name: g.rgb.name, rgb: g.rgb, depth: g.depth, mask: g.mask,
      viewpoint: vp ? { elevation_deg: Number(vp[1]), azimuth_deg: Number(vp[2]) } : null,
    });
  }
  views.sort((a, b) => a.name.localeCompare(b.name, undefined, { numeric: true }));
  return { views, ignored };
}

function renderViewsTable(table, curvePoints, offered) {
  clear(table);
  table.append(curvePoints.length
    ? h('caption', { class: 'visually-hidden', text: 'Views offered to the session, with what it made of each' })
    : h('caption', { class: 'table-note muted', text: 'No views offered yet.' }));
  table.append(h('thead', null, h('tr', null,
    h('th', { scope: 'col', text: '#' }),
    h('th', { scope: 'col', text: 'View' }),
    h('th', { scope: 'col', text: 'Selected' }),
    h('th', { scope: 'col', class: 'num', text: 'Margin' }),
    h('th', { scope: 'col', class: 'num', text: 'Covered' }))));
  const body = h('tbody');
  let previousSelected = 0;
  curvePoints.forEach((point, index) => {
    const selected = point.selected > previousSelected;
    previousSelected = point.selected;
    const name = offered && offered[index] ? offered[index].name : `view ${index + 1}`;
    body.append(h('tr', { dataset: { recognised: point.recognised ? 'true' : 'false' } },
      h('td', { class: 'num muted', text: String(point.captured) }),
      h('td', { class: 'file-name', title: name, text: name }),
      h('td', null, h('span', { class: `tag ${selected ? 'yes' : 'no'}`, text: selected ? 'yes' : 'no' })),
      h('td', { class: 'num', title: point.recognised ? 'recognised on arrival' : 'not recognised on arrival' },
        `${point.arrival_margin.toFixed(2)} `, h('span', { class: point.recognised ? 'ok-mark' : 'miss-mark', text: point.recognised ? '✓' : '✗', 'aria-label': point.recognised ? 'recognised' : 'not recognised' })),
      h('td', { class: 'num', text: fmtPct(point.covered) })));
  });
  table.append(body);
  table.dataset.empty = curvePoints.length ? 'false' : 'true';
}
