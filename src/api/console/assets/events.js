// Live updates: one streaming fetch of /v1/events, parsed by hand because EventSource cannot send
// Authorization. Reconnects with exponential backoff; a silent stream (no keep-alive for 45 s) counts
// as dead, since a proxy may hold a broken connection open forever. What moved is handed to a callback,
// so the stream knows nothing of the pages it wakes.

import { $ } from './dom.js';
import { showError } from './notices.js';
import { live } from './state.js';
import { authHeaders } from './api.js';
import { sleep } from './timing.js';

// `token` moves on every start and stop: a loop from an earlier start sees it changed and ends instead of
// reconnecting.
const stream = {
  controller: null,
  token: 0,
};

export function setLive(connected) {
  live.connected = connected;
  const badge = $('#live');
  badge.textContent = connected ? 'live' : 'offline';
  badge.dataset.state = connected ? 'live' : 'offline';
  badge.title = connected ? 'Receiving live updates' : 'Not receiving live updates; reconnecting';
}

/** Starts the stream; `notify(kind, payload)` hears 'change' with what moved and 'stats' with the report. */
export function startEvents(notify) {
  stopEvents();
  stream.token += 1;
  runEventStream(stream.token, notify);
}

export function stopEvents() {
  stream.token += 1;
  if (stream.controller) stream.controller.abort();
  stream.controller = null;
  setLive(false);
}

async function runEventStream(token, notify) {
  let backoff = 1000;
  while (token === stream.token) {
    const controller = new AbortController();
    stream.controller = controller;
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
        buffer = drainEventBlocks(buffer, (type, data) => dispatchEvent(type, data, notify));
      }
    } catch (_) {
      // Dropped, refused or aborted: all end in the same reconnect below.
    } finally {
      clearTimeout(watchdog);
    }
    if (token !== stream.token) return;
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

function dispatchEvent(type, data, notify) {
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
    if (moved.network || moved.unknowns || moved.teaching || moved.observation) notify('change', moved);
  } else if (type === 'stats') {
    live.lastStats = payload;
    notify('stats', payload);
  }
}
