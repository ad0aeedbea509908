// lore console: the pages tutors and operators use in a browser.
//
// Native ES modules with no build step: the files are embedded in the server binary as they are and served
// under a Content-Security-Policy that allows only this server's own scripts (no inline script, style or
// handler attribute). They sit flat beside index.html because the server serves single file names only.
// This entry module only wires the page's fixed controls and starts; each page has its own module, and
// imports run from pages to the shared helpers, never back.

import { $ } from './dom.js';
import { clearError } from './notices.js';
import { session } from './state.js';
import { onKeyRejected, storedKey } from './api.js';
import { setLive } from './events.js';
import { route } from './router.js';
import { identify, onLoginSubmit, signOut } from './signin.js';

async function boot() {
  $('#login').addEventListener('submit', onLoginSubmit);
  $('#sign-out').addEventListener('click', () => signOut());
  $('#error-close').addEventListener('click', clearError);
  window.addEventListener('hashchange', route);
  onKeyRejected(signOut);
  setLive(false);
  session.key = storedKey();
  await identify(session.key);
}

if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', boot);
else boot();
