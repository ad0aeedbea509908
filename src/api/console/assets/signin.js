// Sign-in and sign-out: the console asks the server who a key belongs to rather than trusting anything the
// page knows, and refuses roles it has no page for (robots, monitors) with a reason instead of an empty page.

import { $, clear } from './dom.js';
import { clearError } from './notices.js';
import { live, session, teachState } from './state.js';
import { api, dropKey, keepKey } from './api.js';
import { forgetAllImages } from './images.js';
import { startEvents, stopEvents } from './events.js';
import { notifyPage, pagesForRole, renderNav, route, unmountPage } from './router.js';

const ROLE_REFUSALS = {
  robot: 'This key belongs to a robot: the console is for tutors and operators.',
  monitor: 'This key belongs to a monitor: the console is for tutors and operators.',
};

/** Asks whoami with `key` (empty: none) and signs in, or shows the login form with the reason. */
export async function identify(key) {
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
  keepKey(key);
  signIn(who);
}

export function onLoginSubmit(event) {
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
  startEvents(notifyPage);
  route();
}

export function signOut(reason) {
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
  forgetAllImages();
  // The next person to sign in starts on their own default page, not on the last one's.
  history.replaceState(null, '', location.pathname + location.search);
  showLogin();
  $('#login-error').textContent = reason || '';
}

function forgetKey() {
  dropKey();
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
