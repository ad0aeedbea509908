// Knowledge (tutor+): every category and instance with the views it rests on, so a tutor can see what the
// fleet knows before teaching more; operators may forget. Sections are reconciled, not rebuilt, on a live
// change, so thumbnails, scroll position and focus survive another tutor's work.

import { $, $$, clear, h } from './dom.js';
import { accuracyText, fmtBytes, fmtCount, labelText, plural, timeElement } from './format.js';
import { announce, showError } from './notices.js';
import { session } from './state.js';
import { api, seg } from './api.js';
import { coalesced } from './timing.js';
import { authImage } from './images.js';
import { accuracyBar, loadingNote, pageHeader } from './widgets.js';
import { confirmDialog } from './confirm.js';

const THUMBS_PER_INSTANCE = 12;
const collapsedCategories = new Set();

export function mountKnowledge(main, ctx) {
  const mayForget = session.who.role === 'operator';
  const state = { knowledge: null, viewLists: new Map(), sections: new Map() };
  const search = h('input', {
    id: 'knowledge-search', type: 'search', placeholder: 'cup, cup1, …', autocomplete: 'off', spellcheck: false,
  });
  const summary = h('p', { class: 'muted', id: 'knowledge-summary', 'aria-live': 'polite' });
  const list = h('div', { class: 'category-list' });
  const empty = h('p', { class: 'empty', id: 'knowledge-empty', hidden: true });

  main.append(
    pageHeader('Knowledge', 'Every category and instance the fleet knows, with the views it keeps.',
      h('div', { class: 'search-field' },
        h('label', { for: 'knowledge-search', text: 'Search categories and instances' }), search)),
    summary, empty, list);
  const loading = loadingNote('Loading what the fleet knows…');
  list.append(loading);

  // Thumbnails are fetched only for instances scrolled near the viewport.
  const observer = new IntersectionObserver((entries) => {
    for (const entry of entries) {
      if (!entry.isIntersecting) continue;
      observer.unobserve(entry.target);
      fillThumbnails(entry.target);
    }
  }, { rootMargin: '300px 0px' });

  search.addEventListener('input', applyFilter);

  /**
   * Reconciles the sections with the data: a category whose figures did not change keeps its node (and
   * so its thumbnails, scroll position and focus); only changed ones are rebuilt. Nodes already in place
   * are never moved, since moving a node drops the focus inside it.
   */
  function render() {
    const categories = (state.knowledge && state.knowledge.categories) || [];
    if (loading.isConnected) loading.remove();
    const wanted = [];
    const next = new Map();
    for (const c of categories) {
      const key = JSON.stringify(c);
      const previous = state.sections.get(c.category);
      const node = previous && previous.key === key ? previous.node : categorySection(c);
      next.set(c.category, { key, node });
      wanted.push(node);
    }
    for (const [category, { node }] of state.sections) {
      if (next.get(category) && next.get(category).node === node) continue;
      for (const thumbs of $$('.thumbs', node)) observer.unobserve(thumbs);
      node.remove();
    }
    let cursor = list.firstElementChild;
    for (const node of wanted) {
      if (node === cursor) {
        cursor = cursor.nextElementSibling;
      } else {
        list.insertBefore(node, cursor);
      }
    }
    state.sections = next;
    applyFilter();
  }

  function categorySection(c) {
    const instances = c.instances || [];
    const section = h('section', { class: 'category card', dataset: { category: c.category }, 'aria-labelledby': `cat-${cssId(c.category)}` });
    const header = h('div', { class: 'category-header' },
      h('div', null,
        h('h2', { id: `cat-${cssId(c.category)}`, text: c.category }),
        h('p', { class: 'facts' },
          fact(plural(instances.filter((i) => i.instance !== null).length, 'instance')),
          fact(plural(c.nodes, 'node')),
          fact(plural(c.views, 'stored view')),
          fact(fmtBytes(c.view_bytes)),
          fact(`${plural(c.inputs, 'input')} learned`))),
      h('dl', { class: 'category-meta' },
        h('div', null, h('dt', { text: 'Held-out accuracy' }), h('dd', null, accuracyBar(heldOutFraction(c.held_out), accuracyText(c.held_out)))),
        h('div', null, h('dt', { text: 'Last change' }), h('dd', null, timeElement(c.last_change))),
        (c.corrected_to || c.mistaken_for)
          ? h('div', null, h('dt', { text: 'Corrections' }), h('dd', { text: `missed ${fmtCount(c.corrected_to || 0)}, mistaken for ${fmtCount(c.mistaken_for || 0)}` }))
          : null),
      mayForget ? h('button', {
        type: 'button', class: 'button danger-quiet forget-category', text: 'Forget category',
        'aria-describedby': `cat-${cssId(c.category)}`, onclick: () => forgetCategory(c),
      }) : null);
    const listId = `list-${cssId(c.category)}`;
    const items = h('ul', { class: 'instance-list', id: listId });
    for (const instance of instances) items.append(instanceItem(c, instance));
    // Collapsing is remembered per category for the tab, so a re-render after a change keeps it.
    const collapsed = collapsedCategories.has(c.category);
    items.hidden = collapsed;
    const toggle = h('button', {
      type: 'button', class: 'button quiet small toggle-instances', 'aria-expanded': collapsed ? 'false' : 'true',
      'aria-controls': listId, text: collapsed ? `Show ${plural(instances.length, 'instance')}` : 'Hide instances',
      onclick: () => {
        const hide = !items.hidden;
        items.hidden = hide;
        if (hide) collapsedCategories.add(c.category);
        else collapsedCategories.delete(c.category);
        toggle.setAttribute('aria-expanded', hide ? 'false' : 'true');
        toggle.textContent = hide ? `Show ${plural(instances.length, 'instance')}` : 'Hide instances';
      },
    });
    header.querySelector('h2').after(toggle);
    section.append(header, items);
    return section;
  }

  function instanceItem(c, i) {
    const name = i.instance === null ? '(no instance)' : i.instance;
    const thumbs = h('div', {
      class: 'thumbs',
      dataset: { category: c.category, instance: i.instance === null ? '' : i.instance, views: String(i.views), change: String(i.last_change || 0) },
    });
    const cached = state.viewLists.get(thumbsKey(thumbs));
    if (i.views === 0) thumbs.append(h('p', { class: 'muted small', text: 'No stored views.' }));
    else if (cached) drawThumbnails(thumbs, cached);
    else observer.observe(thumbs);
    const headingId = `inst-${cssId(`${c.category}/${name}`)}`;
    return h('li', { class: 'instance', dataset: { instance: i.instance === null ? '' : i.instance } },
      h('div', { class: 'instance-header' },
        h('h3', { id: headingId, class: i.instance === null ? 'muted' : null, text: name }),
        h('p', { class: 'facts' },
          fact(plural(i.nodes, 'node')), fact(plural(i.views, 'view')), fact(fmtBytes(i.view_bytes)),
          fact(`accuracy ${accuracyText(i.held_out)}`), fact(null, timeElement(i.last_change))),
        mayForget && i.instance !== null ? h('button', {
          type: 'button', class: 'button danger-quiet small forget-instance', text: 'Forget instance',
          'aria-describedby': headingId, onclick: () => forgetInstance(c, i),
        }) : null),
      thumbs);
  }

  /** The view list of a thumbnail box is reused while the instance's count and last change stay. */
  function thumbsKey(container) {
    const { category, instance, views, change } = container.dataset;
    return [category, instance, views, change].join('\u0000');
  }

  async function fillThumbnails(container) {
    const category = container.dataset.category;
    const instance = container.dataset.instance || null;
    const cacheKey = thumbsKey(container);
    let views = state.viewLists.get(cacheKey);
    if (!views) {
      try {
        const path = instance === null
          ? `/v1/classes/${seg(category)}/views`
          : `/v1/classes/${seg(category)}/${seg(instance)}/views`;
        const body = await api(path);
        views = body.views.filter((v) => (instance === null ? !v.instance : v.instance === instance));
        state.viewLists.set(cacheKey, views);
      } catch (error) {
        if (!ctx.alive()) return;
        if (error.status === 404) {
          container.append(h('p', { class: 'muted small', text: 'No stored views.' }));
        } else {
          container.append(h('p', { class: 'error-text small', text: `Views could not be loaded (${error.code}).` }));
          if (error.status === 403) showError(error);
        }
        return;
      }
    }
    if (!ctx.alive() || !container.isConnected) return;
    drawThumbnails(container, views);
  }

  function drawThumbnails(container, views) {
    const label = labelText(container.dataset.category, container.dataset.instance || null);
    clear(container);
    const strip = h('ul', { class: 'thumb-strip' });
    for (const view of views.slice(0, THUMBS_PER_INSTANCE)) {
      strip.append(h('li', null, authImage(view.thumbnail, `stored view ${view.id} of ${label}`, 'thumb')));
    }
    container.append(strip);
    if (views.length > THUMBS_PER_INSTANCE) {
      container.append(h('p', { class: 'more-note muted small', text: `+${views.length - THUMBS_PER_INSTANCE} more` }));
    }
  }

  function applyFilter() {
    const query = search.value.trim().toLowerCase();
    let shownCategories = 0;
    let shownInstances = 0;
    const sections = $$('section.category', list);
    for (const section of sections) {
      const categoryMatches = !query || section.dataset.category.toLowerCase().includes(query);
      let anyInstance = false;
      for (const item of $$('li.instance', section)) {
        const matches = categoryMatches || item.dataset.instance.toLowerCase().includes(query);
        item.hidden = !matches;
        if (matches) {
          anyInstance = true;
          shownInstances += 1;
        }
      }
      const visible = categoryMatches || anyInstance;
      section.hidden = !visible;
      // A search shows what matches even inside a collapsed category.
      const instanceList = $('.instance-list', section);
      if (instanceList) instanceList.hidden = !query && collapsedCategories.has(section.dataset.category);
      if (visible) shownCategories += 1;
    }
    const total = sections.length;
    if (!total) {
      summary.textContent = '';
      empty.hidden = false;
      empty.textContent = 'Nothing learned yet. Teach an object on the Teach page, or label unknowns.';
    } else if (!shownCategories) {
      summary.textContent = '';
      empty.hidden = false;
      empty.textContent = `No category or instance matches “${search.value.trim()}”.`;
    } else {
      empty.hidden = true;
      summary.textContent = query
        ? `${plural(shownCategories, 'category', 'categories')} and ${plural(shownInstances, 'instance')} match.`
        : `${plural(total, 'category', 'categories')}.`;
    }
  }

  async function forgetCategory(c) {
    const instances = (c.instances || []).filter((i) => i.instance !== null).length;
    const message = `Forget category ${c.category}: ${plural(instances, 'instance')}, ${plural(c.nodes, 'node')} and ${plural(c.views, 'stored view')} will be deleted.`;
    if (!(await confirmDialog(message, `Forget category ${c.category}?`))) return;
    try {
      await forgetLabel(c.category, null);
    } catch (error) {
      showError(error, `Forget ${c.category}`);
      return;
    }
    removeCategory(c.category);
    announce(`Forgot category ${c.category}.`);
    refresh();
  }

  async function forgetInstance(c, i) {
    const label = labelText(c.category, i.instance);
    const message = `Forget instance ${label}: ${plural(i.nodes, 'node')} and ${plural(i.views, 'stored view')} will be deleted.`;
    if (!(await confirmDialog(message, `Forget instance ${label}?`))) return;
    try {
      await forgetLabel(c.category, i.instance);
    } catch (error) {
      showError(error, `Forget ${label}`);
      return;
    }
    const section = sectionFor(c.category);
    const item = section && $$('li.instance', section).find((li) => li.dataset.instance === i.instance);
    if (item) item.remove();
    announce(`Forgot instance ${label}.`);
    refresh();
  }

  function sectionFor(category) {
    return $$('section.category', list).find((sec) => sec.dataset.category === category);
  }

  function removeCategory(category) {
    const section = sectionFor(category);
    if (section) section.remove();
    if (state.knowledge) state.knowledge.categories = state.knowledge.categories.filter((c) => c.category !== category);
    applyFilter();
  }

  async function load() {
    state.knowledge = await api('/v1/knowledge');
    if (ctx.alive()) render();
  }

  const refresh = coalesced(load, 800);

  load().catch((error) => {
    if (!ctx.alive()) return;
    showError(error);
    loading.remove();
    empty.hidden = false;
    empty.textContent = 'The knowledge could not be loaded.';
  }).finally(() => ctx.loaded());

  return {
    onChange(moved) {
      if (moved.network) refresh();
    },
    unmount() {
      observer.disconnect();
    },
  };
}

function heldOutFraction(heldOut) {
  return heldOut && heldOut.samples ? heldOut.correct / heldOut.samples : null;
}

function fact(text, node) {
  return h('span', { class: 'fact' }, text, node);
}

/** An id-safe token for a label (labels may hold any character). */
function cssId(text) {
  let hash = 0;
  for (const ch of text) hash = (Math.imul(hash, 31) + ch.codePointAt(0)) | 0;
  return `${text.replace(/[^A-Za-z0-9_-]/g, '').slice(0, 24)}-${(hash >>> 0).toString(36)}`;
}

/** Forgets a label; a label with '/' or too long for a path goes in a body instead. */
function forgetLabel(category, instance) {
  const inPath = !/[/\\]/.test(category + (instance || '')) && (category.length + (instance || '').length) < 200;
  if (inPath) {
    const path = instance === null ? `/v1/classes/${seg(category)}` : `/v1/classes/${seg(category)}/${seg(instance)}`;
    return api(path, { method: 'DELETE' });
  }
  return api('/v1/classes:forget', { method: 'POST', json: instance === null ? { category } : { category, instance } });
}
