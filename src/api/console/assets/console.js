// lore console: the pages tutors and operators use in a browser.
//
// Plain ES2020 in one file, no build step: the assets are embedded in the server binary and served under
// a Content-Security-Policy that forbids inline scripts, inline styles and handler attributes, so every
// element is built here with DOM calls and every style lives in console.css.
//
// Layout of this file: small helpers (DOM, formatting), the API client (key + errors), the live event
// stream (SSE parsed by hand), the router, one mount function per page, and the SVG chart helpers.
'use strict';

(() => {
  // ---------------------------------------------------------------------------------------------------
  // DOM helpers

  /** Creates an element; `props` are properties or attributes, `children` strings or nodes. */
  function h(tag, props, ...children) {
    const node = document.createElement(tag);
    applyProps(node, props);
    appendChildren(node, children);
    return node;
  }

  const SVG_NS = 'http://www.w3.org/2000/svg';

  /** Creates an SVG element; every prop becomes an attribute (presentation attributes are allowed by the CSP). */
  function s(tag, attrs, ...children) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [name, value] of Object.entries(attrs || {})) {
      if (value !== undefined && value !== null && value !== false) node.setAttribute(name, String(value));
    }
    appendChildren(node, children);
    return node;
  }

  function applyProps(node, props) {
    for (const [name, value] of Object.entries(props || {})) {
      if (value === undefined || value === null || value === false) continue;
      if (name === 'class') node.className = value;
      else if (name === 'text') node.textContent = value;
      else if (name === 'dataset') Object.assign(node.dataset, value);
      else if (name.startsWith('on') && typeof value === 'function') node.addEventListener(name.slice(2), value);
      else if (name in node && typeof value !== 'string') node[name] = value;
      else node.setAttribute(name, value === true ? '' : String(value));
    }
  }

  function appendChildren(node, children) {
    for (const child of children.flat(Infinity)) {
      if (child === undefined || child === null || child === false) continue;
      node.append(child instanceof Node ? child : String(child));
    }
  }

  const $ = (selector, root = document) => root.querySelector(selector);
  const $$ = (selector, root = document) => Array.from(root.querySelectorAll(selector));

  function clear(node) {
    while (node.firstChild) node.removeChild(node.firstChild);
  }

  // ---------------------------------------------------------------------------------------------------
  // Formatting

  const numberFormat = new Intl.NumberFormat();

  function fmtCount(n) {
    return n === undefined || n === null ? '—' : numberFormat.format(n);
  }

  function fmtBytes(bytes) {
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

  function fmtPct(fraction, digits = 0) {
    if (fraction === undefined || fraction === null || Number.isNaN(fraction)) return '—';
    return `${(fraction * 100).toFixed(digits)}%`;
  }

  function plural(n, one, many = `${one}s`) {
    return `${fmtCount(n)} ${n === 1 ? one : many}`;
  }

  function fmtLocalTime(unixSeconds) {
    if (!unixSeconds) return '—';
    return new Date(unixSeconds * 1000).toLocaleString(undefined, {
      year: 'numeric', month: 'short', day: 'numeric', hour: '2-digit', minute: '2-digit',
    });
  }

  function fmtAge(seconds) {
    if (seconds === undefined || seconds === null || Number.isNaN(seconds)) return '—';
    const s = Math.max(0, Math.round(seconds));
    if (s < 60) return `${s} s`;
    if (s < 3600) return `${Math.floor(s / 60)} min ${s % 60} s`;
    if (s < 86400) return `${Math.floor(s / 3600)} h ${Math.floor((s % 3600) / 60)} min`;
    return `${Math.floor(s / 86400)} d ${Math.floor((s % 86400) / 3600)} h`;
  }

  function fmtAgo(unixSeconds) {
    if (!unixSeconds) return '';
    const seconds = Date.now() / 1000 - unixSeconds;
    if (seconds < 45) return 'just now';
    return `${fmtAge(seconds).split(' ').slice(0, 2).join(' ')} ago`;
  }

  /** A <time> element: local time as text, ISO in the attribute, the relative age as tooltip. */
  function timeElement(unixSeconds, compact = false) {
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

  function labelText(category, instance) {
    return instance ? `${category}/${instance}` : category;
  }

  function accuracyText(heldOut) {
    if (!heldOut || !heldOut.samples) return '—';
    return `${fmtPct(heldOut.correct / heldOut.samples)} of ${fmtCount(heldOut.samples)}`;
  }

  const nowSeconds = () => Date.now() / 1000;
  const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

  // ---------------------------------------------------------------------------------------------------
  // Status and error areas (shared by all pages, outside #page so they survive page changes)

  function showError(error, context) {
    const code = error && error.code ? error.code : 'error';
    const message = error && error.message ? error.message : String(error);
    const box = $('#error');
    clear(box);
    if (context) box.append(h('span', { class: 'error-context', text: `${context}: ` }));
    box.append(h('strong', { class: 'error-code', text: code }), ' ', h('span', { class: 'error-message', text: message }));
    $('#error-bar').hidden = false;
  }

  function clearError() {
    clear($('#error'));
    $('#error-bar').hidden = true;
  }

  let statusTimer = null;

  function announce(text) {
    const box = $('#status');
    box.textContent = text;
    box.dataset.visible = 'true';
    clearTimeout(statusTimer);
    // The message stays readable for a while, then fades; the text itself stays for assistive tech and tests.
    statusTimer = setTimeout(() => { box.dataset.visible = 'false'; }, 8000);
  }

  // ---------------------------------------------------------------------------------------------------
  // API client: every data call goes through here, with the key and the stable error shape.

  const KEY_STORAGE = 'lore.key';

  const session = {
    key: sessionStorage.getItem(KEY_STORAGE) || '',
    who: null,
    signedIn: false,
  };

  class ApiError extends Error {
    constructor(status, code, message) {
      super(message);
      this.status = status;
      this.code = code;
    }
  }

  function authHeaders() {
    return session.key ? { Authorization: `Bearer ${session.key}` } : {};
  }

  /**
   * Calls the API. Resolves to the parsed JSON (or a Blob with `as: 'blob'`); rejects with an ApiError that
   * carries the server's `error.code` and `error.message`, or `network_error` when nothing answered.
   */
  async function api(path, { method = 'GET', json, form, as = 'json', signal, key } = {}) {
    const headers = key !== undefined ? (key ? { Authorization: `Bearer ${key}` } : {}) : authHeaders();
    let body;
    if (json !== undefined) {
      headers['Content-Type'] = 'application/json';
      body = JSON.stringify(json);
    } else if (form) {
      body = form;
    }
    let response;
    try {
      response = await fetch(path, { method, headers, body, signal, cache: 'no-store' });
    } catch (error) {
      if (error.name === 'AbortError') throw error;
      throw new ApiError(0, 'network_error', 'The server could not be reached.');
    }
    if (!response.ok) {
      let code = `http_${response.status}`;
      let message = response.statusText || 'request failed';
      try {
        const payload = await response.json();
        if (payload && payload.error) {
          code = payload.error.code || code;
          message = payload.error.message || message;
        }
      } catch (_) {
        // Not every failure has a JSON body (a proxy in between, say); the status says enough.
      }
      const error = new ApiError(response.status, code, message);
      // A key revoked while the page is open: back to the login form instead of a page of failures.
      if (response.status === 401 && key === undefined && session.signedIn) signOut('The key was not accepted.');
      throw error;
    }
    if (as === 'blob') return response.blob();
    if (as === 'none') return null;
    const text = await response.text();
    return text ? JSON.parse(text) : null;
  }

  /** Path segment for a label; labels are arbitrary UTF-8 and may contain '%', '?', '#'. */
  const seg = (text) => encodeURIComponent(text);

  // Image blobs are fetched with the key (an <img src> cannot send Authorization) and shown as blob: URLs,
  // cached by address so a re-render does not fetch again. Few run at once so that a big category does not
  // queue dozens of requests in front of the page's own data calls.
  const imageCache = new Map();
  const imageQueue = [];
  let imagesInFlight = 0;
  const MAX_IMAGE_FETCHES = 4;

  function loadImage(path) {
    if (imageCache.has(path)) return imageCache.get(path);
    const promise = new Promise((resolve, reject) => {
      imageQueue.push({ path, resolve, reject });
      pumpImages();
    });
    imageCache.set(path, promise);
    promise.catch(() => imageCache.delete(path));
    return promise;
  }

  function pumpImages() {
    while (imagesInFlight < MAX_IMAGE_FETCHES && imageQueue.length) {
      const job = imageQueue.shift();
      imagesInFlight += 1;
      api(job.path, { as: 'blob' })
        .then((blob) => job.resolve(URL.createObjectURL(blob)), job.reject)
        .finally(() => {
          imagesInFlight -= 1;
          pumpImages();
        });
    }
  }

  function forgetImage(path) {
    const cached = imageCache.get(path);
    if (!cached) return;
    imageCache.delete(path);
    cached.then((url) => URL.revokeObjectURL(url), () => {});
  }

  // Images marked lazy start fetching only when they come near the viewport: a full unknown queue is
  // hundreds of crops, and the ones on screen should not wait behind the ones below.
  const lazyImages = new IntersectionObserver((entries) => {
    for (const entry of entries) {
      if (!entry.isIntersecting) continue;
      lazyImages.unobserve(entry.target);
      const start = entry.target.loreStart;
      delete entry.target.loreStart;
      if (start) start();
    }
  }, { rootMargin: '400px 0px' });

  /** An <img> whose source is fetched with the key; a failure leaves a labelled placeholder. */
  function authImage(path, alt, className, { lazy = false } = {}) {
    const img = h('img', { class: className, alt, decoding: 'async', width: 96, height: 96 });
    img.dataset.state = 'loading';
    const start = () => fillImage(img, path, alt);
    if (lazy && !imageCache.has(path)) {
      img.loreStart = start;
      lazyImages.observe(img);
    } else {
      start();
    }
    return img;
  }

  function fillImage(img, path, alt) {
    loadImage(path).then(
      (url) => {
        img.src = url;
        img.dataset.state = 'ready';
      },
      (error) => {
        img.dataset.state = 'failed';
        img.title = `${alt}: ${error.message}`;
        if (error.status === 403) showError(error, 'Image');
      },
    );
  }

  // ---------------------------------------------------------------------------------------------------
  // Live updates: one streaming fetch of /v1/events, parsed by hand because EventSource cannot send
  // Authorization. Reconnects with exponential backoff; a silent stream (no keep-alive for 45 s) counts
  // as dead, since a proxy may hold a broken connection open forever.

  const live = {
    controller: null,
    connected: false,
    lastChange: null,
    lastStats: null,
    token: 0,
  };

  function setLive(connected) {
    live.connected = connected;
    const badge = $('#live');
    badge.textContent = connected ? 'live' : 'offline';
    badge.dataset.state = connected ? 'live' : 'offline';
    badge.title = connected ? 'Receiving live updates' : 'Not receiving live updates; reconnecting';
  }

  function startEvents() {
    stopEvents();
    live.token += 1;
    runEventStream(live.token);
  }

  function stopEvents() {
    live.token += 1;
    if (live.controller) live.controller.abort();
    live.controller = null;
    setLive(false);
  }

  async function runEventStream(token) {
    let backoff = 1000;
    while (token === live.token) {
      const controller = new AbortController();
      live.controller = controller;
      let watchdog = null;
      const feedWatchdog = () => {
        clearTimeout(watchdog);
        watchdog = setTimeout(() => controller.abort(), 45000);
      };
      try {
        const response = await fetch('/v1/events', {
          headers: { ...authHeaders(), Accept: 'text/event-stream' },
          signal: controller.signal,
          cache: 'no-store',
        });
        if (response.status === 403) {
          // Not silently: the page works without live updates, but the reason should be visible.
          let message = 'live updates are not allowed for this key';
          try {
            const payload = await response.json();
            if (payload && payload.error) message = payload.error.message;
          } catch (_) {
            // The status says enough.
          }
          showError({ code: 'forbidden', message }, 'Live updates');
          backoff = 30000;
        }
        if (!response.ok || !response.body) throw new Error(`events answered ${response.status}`);
        setLive(true);
        backoff = 1000;
        feedWatchdog();
        const reader = response.body.getReader();
        const decoder = new TextDecoder();
        let buffer = '';
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          feedWatchdog();
          buffer += decoder.decode(value, { stream: true });
          buffer = drainEventBlocks(buffer, dispatchEvent);
        }
      } catch (_) {
        // Dropped, refused or aborted: all end in the same reconnect below.
      } finally {
        clearTimeout(watchdog);
      }
      if (token !== live.token) return;
      setLive(false);
      await sleep(backoff + Math.random() * 500);
      backoff = Math.min(backoff * 2, 30000);
    }
  }

  /** Takes every complete event block (ended by a blank line) off the buffer; returns what is left. */
  function drainEventBlocks(buffer, onEvent) {
    const normalised = buffer.replace(/\r\n?/g, '\n');
    const blocks = normalised.split('\n\n');
    const rest = blocks.pop();
    for (const block of blocks) {
      const event = parseEventBlock(block);
      if (event) onEvent(event.type, event.data);
    }
    return rest;
  }

  /** One SSE block -> {type, data}; comments (keep-alives) and empty blocks give null. */
  function parseEventBlock(block) {
    let type = 'message';
    const data = [];
    for (const line of block.split('\n')) {
      if (!line || line.startsWith(':')) continue;
      const colon = line.indexOf(':');
      const field = colon < 0 ? line : line.slice(0, colon);
      let value = colon < 0 ? '' : line.slice(colon + 1);
      if (value.startsWith(' ')) value = value.slice(1);
      if (field === 'event') type = value;
      else if (field === 'data') data.push(value);
    }
    if (!data.length) return null;
    return { type, data: data.join('\n') };
  }

  function dispatchEvent(type, data) {
    let payload;
    try {
      payload = JSON.parse(data);
    } catch (_) {
      return;
    }
    if (type === 'change') {
      const previous = live.lastChange;
      live.lastChange = payload;
      // The first change after page load is only a baseline: the page has just fetched its data. After
      // a reconnect it is compared with the last one seen, which catches what was missed while offline.
      if (!previous) return;
      const differs = (...keys) => keys.some((key) => payload[key] !== previous[key]);
      // `generation`, `nodes` and `stored_views` move when something was learned or forgotten. The
      // change counters move on every change of the queue and of the sessions, even when their lengths
      // stay the same (one crop labelled as another arrives).
      const sessions = differs('session_changes');
      const moved = {
        network: differs('generation', 'nodes', 'stored_views'),
        unknowns: differs('unknowns', 'unknown_changes'),
        teaching: differs('teaching') || sessions,
        observation: differs('observation') || sessions,
      };
      if (moved.network || moved.unknowns || moved.teaching || moved.observation) notifyPage('change', moved);
    } else if (type === 'stats') {
      live.lastStats = payload;
      notifyPage('stats', payload);
    }
  }

  // ---------------------------------------------------------------------------------------------------
  // Router: hash routes, pages by role.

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

  function pagesForRole(role) {
    return PAGES.filter((page) => page.roles.includes(role));
  }

  function defaultPage(role) {
    return role === 'operator' ? 'overview' : 'tutor';
  }

  function renderNav() {
    const nav = $('#nav');
    clear(nav);
    const list = h('ul', { class: 'nav-list' });
    for (const page of pagesForRole(session.who.role)) {
      list.append(h('li', null, h('a', { href: `#/${page.id}`, dataset: { page: page.id }, text: page.title })));
    }
    nav.append(list);
    nav.hidden = false;
  }

  function route() {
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

  function unmountPage() {
    if (router.current && router.current.controller.unmount) router.current.controller.unmount();
    router.current = null;
    router.generation += 1;
  }

  function notifyPage(kind, payload) {
    const current = router.current;
    if (!current) return;
    const handler = kind === 'change' ? current.controller.onChange : current.controller.onStats;
    if (handler) handler(payload);
  }

  /**
   * Wraps a refresh so that events arriving in a burst cause one fetch at a time: a call while one runs
   * marks it pending, and it runs once more afterwards. Errors go to the error area.
   */
  function coalesced(fn, minGapMs = 400) {
    let running = false;
    let pending = false;
    const run = async () => {
      if (running) {
        pending = true;
        return;
      }
      running = true;
      try {
        await fn();
      } catch (error) {
        if (error.name !== 'AbortError') showError(error);
      } finally {
        await sleep(minGapMs);
        running = false;
        if (pending) {
          pending = false;
          run();
        }
      }
    };
    return run;
  }

  /** Page header: title, optional subtitle, optional tools on the right. */
  function pageHeader(title, subtitle, ...tools) {
    return h('div', { class: 'page-header' },
      h('div', null, h('h1', { text: title }), subtitle ? h('p', { class: 'muted subtitle', text: subtitle }) : null),
      tools.length ? h('div', { class: 'page-tools' }, tools) : null);
  }

  function loadingNote(text = 'Loading…') {
    return h('p', { class: 'loading muted', text });
  }

  // ---------------------------------------------------------------------------------------------------
  // Sign-in

  const ROLE_REFUSALS = {
    robot: 'This key belongs to a robot: the console is for tutors and operators.',
    monitor: 'This key belongs to a monitor: the console is for tutors and operators.',
  };

  async function boot() {
    $('#login').addEventListener('submit', onLoginSubmit);
    $('#sign-out').addEventListener('click', () => signOut());
    $('#error-close').addEventListener('click', clearError);
    window.addEventListener('hashchange', route);
    setLive(false);
    await identify(session.key);
  }

  /** Asks whoami with `key` (empty: none) and signs in, or shows the login form with the reason. */
  async function identify(key) {
    const loginError = $('#login-error');
    loginError.textContent = '';
    let who;
    try {
      who = await api('/v1/whoami', { key });
    } catch (error) {
      if (error.status === 401) {
        forgetKey();
        // A stored key that no longer works is worth saying; a first visit to a keyed server is not.
        if (key) loginError.textContent = 'The key was not accepted.';
        showLogin();
        return;
      }
      if (error.status === 403) {
        // Every valid key may ask who it is; a refusal here means the key may use nothing.
        forgetKey();
        showLogin();
        loginError.textContent = 'This key may not use the console.';
        return;
      }
      showLogin();
      loginError.textContent = `The server could not tell who you are (${error.code}: ${error.message}).`;
      return;
    }
    if (ROLE_REFUSALS[who.role] || !pagesForRole(who.role).length) {
      forgetKey();
      showLogin();
      loginError.textContent = ROLE_REFUSALS[who.role]
        || `This key has the role ${who.role}: the console is for tutors and operators.`;
      return;
    }
    session.key = key;
    if (key) sessionStorage.setItem(KEY_STORAGE, key);
    signIn(who);
  }

  function onLoginSubmit(event) {
    event.preventDefault();
    const key = $('#login-key').value.trim();
    if (!key) {
      $('#login-error').textContent = 'Type an access key first.';
      $('#login-key').focus();
      return;
    }
    identify(key);
  }

  function signIn(who) {
    session.who = who;
    session.signedIn = true;
    $('#login-panel').hidden = true;
    $('#login-key').value = '';
    $('#page').hidden = false;
    $('#whoami').textContent = `${who.actor} · ${who.role}`;
    $('#sign-out').hidden = !session.key;
    document.body.dataset.role = who.role;
    renderNav();
    live.lastChange = null;
    startEvents();
    route();
  }

  function signOut(reason) {
    forgetKey();
    session.signedIn = false;
    session.who = null;
    stopEvents();
    unmountPage();
    const main = $('#page');
    clear(main);
    main.removeAttribute('data-page');
    main.removeAttribute('data-loaded');
    main.hidden = true;
    $('#nav').hidden = true;
    $('#whoami').textContent = '';
    $('#sign-out').hidden = true;
    delete document.body.dataset.role;
    clearError();
    Object.assign(teachState, { own: null, watchedId: null, status: null, busy: false });
    for (const path of Array.from(imageCache.keys())) forgetImage(path);
    // The next person to sign in starts on their own default page, not on the last one's.
    history.replaceState(null, '', location.pathname + location.search);
    showLogin();
    $('#login-error').textContent = reason || '';
  }

  function forgetKey() {
    session.key = '';
    sessionStorage.removeItem(KEY_STORAGE);
    // A refused key does not stay in the form either.
    $('#login-key').value = '';
  }

  function showLogin() {
    $('#login-panel').hidden = false;
    $('#page').hidden = true;
    $('#nav').hidden = true;
    document.title = 'Sign in · lore console';
    $('#login-key').focus();
  }

  // ---------------------------------------------------------------------------------------------------
  // Overview (operator): figures, growth, calibration, accuracy per class, learner and audit.

  function mountOverview(main, ctx) {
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

  function renderCounters(dl, values, fields) {
    clear(dl);
    if (!values) return;
    for (const [key, label] of fields) {
      const value = values[key];
      dl.append(h('div', { dataset: { counter: key } }, h('dt', { text: label }), h('dd', { text: typeof value === 'number' ? fmtCount(value) : String(value) })));
    }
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

  /** A small horizontal bar with the figure beside it; colour follows the value. */
  function accuracyBar(fraction, text) {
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

  // ---------------------------------------------------------------------------------------------------
  // Knowledge (tutor+): every category and instance, with stored views; operators may forget.

  const THUMBS_PER_INSTANCE = 12;
  const collapsedCategories = new Set();

  function mountKnowledge(main, ctx) {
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

  /** The shared confirmation dialog; resolves true only for the explicit "Forget" button. */
  function confirmDialog(message, title = 'Forget?') {
    const dialog = $('#confirm');
    $('#confirm-title').textContent = title;
    $('#confirm-message').textContent = message;
    const opener = document.activeElement;
    return new Promise((resolve) => {
      dialog.returnValue = '';
      dialog.addEventListener('close', () => {
        resolve(dialog.returnValue === 'yes');
        if (opener && opener.isConnected) opener.focus();
      }, { once: true });
      dialog.showModal();
      $('#confirm-no').focus();
    });
  }

  // ---------------------------------------------------------------------------------------------------
  // Ask the tutor (tutor+): the unknown queue as a grid, triaged from the keyboard.

  const UNKNOWN_PAGE = 200;

  function mountTutor(main, ctx) {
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

  // ---------------------------------------------------------------------------------------------------
  // Teach (tutor+): a teaching session driven from image files, and every open session watched live.

  // The page's own session outlives navigation: a tutor may look at Knowledge and come back.
  const teachState = {
    own: null, // {id, label, offered: [{name, status}], pending: [view], stopped}
    watchedId: null,
    status: null,
    busy: false,
    cancel: false,
  };

  function mountTeach(main, ctx) {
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

  function viewpointText(vp) {
    return `azimuth ${Math.round(vp.azimuth_deg)}°, elevation ${Math.round(vp.elevation_deg)}°`;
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

  // ---------------------------------------------------------------------------------------------------
  // Sessions (tutor+): open observation sessions and their fused beliefs.

  function mountSessions(main, ctx) {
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

  // ---------------------------------------------------------------------------------------------------
  // Chart helpers: plain SVG, drawn in viewBox units (the CSS scales the whole chart to its box).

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
  function renderGrowthChart(svg, points) {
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
  function renderReliability(svg, calibration) {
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
  function drawTeachCurve(svg, status) {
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

  // ---------------------------------------------------------------------------------------------------

  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', boot);
  else boot();
})();
