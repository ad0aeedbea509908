// Hash routes (#/teach), so a reload or a link lands on the same page with no server routes, and pages by
// role: a page a key's role may not use is neither listed nor mounted. One page is mounted at a time; live
// events go to it alone.

import { $, $$, clear, h } from './dom.js';
import { clearError } from './notices.js';
import { session } from './state.js';
import { mountOverview } from './overview.js';
import { mountKnowledge } from './knowledge.js';
import { mountTutor } from './tutor.js';
import { mountTeach } from './teach.js';
import { mountSessions } from './sessions.js';

const PAGES = [
  { id: 'overview', title: 'Overview', roles: ['operator'], mount: mountOverview },
  { id: 'knowledge', title: 'Knowledge', roles: ['operator', 'tutor'], mount: mountKnowledge },
  { id: 'tutor', title: 'Ask the tutor', roles: ['operator', 'tutor'], mount: mountTutor },
  { id: 'teach', title: 'Teach', roles: ['operator', 'tutor'], mount: mountTeach },
  { id: 'sessions', title: 'Sessions', roles: ['operator', 'tutor'], mount: mountSessions },
];

const router = {
  current: null, // {page, controller, generation}
  generation: 0,
};

export function pagesForRole(role) {
  return PAGES.filter((page) => page.roles.includes(role));
}

function defaultPage(role) {
  return role === 'operator' ? 'overview' : 'tutor';
}

export function renderNav() {
  const nav = $('#nav');
  clear(nav);
  const list = h('ul', { class: 'nav-list' });
  for (const page of pagesForRole(session.who.role)) {
    list.append(h('li', null, h('a', { href: `#/${page.id}`, dataset: { page: page.id }, text: page.title })));
  }
  nav.append(list);
  nav.hidden = false;
}

export function route() {
  if (!session.signedIn) return;
  const allowed = pagesForRole(session.who.role);
  const wanted = (location.hash.match(/^#\/([a-z]+)/) || [])[1];
  const page = allowed.find((p) => p.id === wanted);
  if (!page) {
    history.replaceState(null, '', `#/${defaultPage(session.who.role)}`);
    route();
    return;
  }
  if (router.current && router.current.page.id === page.id) return;
  unmountPage();
  for (const link of $$('#nav a')) {
    if (link.dataset.page === page.id) link.setAttribute('aria-current', 'page');
    else link.removeAttribute('aria-current');
  }
  const main = $('#page');
  clear(main);
  main.dataset.page = page.id;
  main.removeAttribute('data-loaded');
  clearError();
  document.title = `${page.title} · lore console`;
  router.generation += 1;
  const generation = router.generation;
  const ctx = {
    alive: () => generation === router.generation,
    loaded: () => {
      if (generation === router.generation) main.dataset.loaded = 'true';
    },
  };
  const controller = page.mount(main, ctx) || {};
  router.current = { page, controller, generation };
}

export function unmountPage() {
  if (router.current && router.current.controller.unmount) router.current.controller.unmount();
  router.current = null;
  router.generation += 1;
}

export function notifyPage(kind, payload) {
  const current = router.current;
  if (!current) return;
  const handler = kind === 'change' ? current.controller.onChange : current.controller.onStats;
  if (handler) handler(payload);
}
