// What outlives a single page and is read by more than one module. It lives in this one module, not on
// window, so whoever reads or resets it says so in its imports.

/** Who is signed in, and with which key (empty: none, on a server without keys). */
export const session = {
  key: '',
  who: null,
  signedIn: false,
};

/**
 * The live event stream as pages see it: the last change marks (to tell what moved after a reconnect) and
 * the last stats report (a page without one falls back to fetching).
 */
export const live = {
  connected: false,
  lastChange: null,
  lastStats: null,
};

// The page's own session outlives navigation: a tutor may look at Knowledge and come back.
export const teachState = {
  own: null, // {id, label, offered: [{name, status}], pending: [view], stopped}
  watchedId: null,
  status: null,
  busy: false,
  cancel: false,
};
