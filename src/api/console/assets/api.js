// Every data call goes through here, so each carries the key and every failure arrives in the same shape
// (the server's `error.code` and `error.message`), which is what the error bar shows. The key is kept in the
// tab's sessionStorage: a reload stays signed in, closing the tab forgets it.

import { session } from './state.js';

const KEY_STORAGE = 'lore.key';

// Signing out unmounts the page and stops the event stream, which this module must not import; the entry
// module hands the sign-out in here instead, so a key revoked while the page is open still ends the session.
let keyRejected = () => {};

/** What to do when the server stops accepting the signed-in key; `handler(reason)`. */
export function onKeyRejected(handler) {
  keyRejected = handler;
}

/** The key this tab signed in with before a reload, or empty. */
export function storedKey() {
  return sessionStorage.getItem(KEY_STORAGE) || '';
}

/** Sends `key` on every call from now on and keeps it for the tab. */
export function keepKey(key) {
  session.key = key;
  if (key) sessionStorage.setItem(KEY_STORAGE, key);
}

export function dropKey() {
  session.key = '';
  sessionStorage.removeItem(KEY_STORAGE);
}

class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export function authHeaders() {
  return session.key ? { Authorization: `Bearer ${session.key}` } : {};
}

/**
 * Calls the API. Resolves to the parsed JSON (or a Blob with `as: 'blob'`); rejects with an ApiError that
 * carries the server's `error.code` and `error.message`, or `network_error` when nothing answered.
 */
export async function api(path, { method = 'GET', json, form, as = 'json', signal, key } = {}) {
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
    if (response.status === 401 && key === undefined && session.signedIn) keyRejected('The key was not accepted.');
    throw error;
  }
  if (as === 'blob') return response.blob();
  if (as === 'none') return null;
  const text = await response.text();
  return text ? JSON.parse(text) : null;
}

/** Path segment for a label; labels are arbitrary UTF-8 and may contain '%', '?', '#'. */
export const seg = (text) => encodeURIComponent(text);
