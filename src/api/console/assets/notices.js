// The error bar and the status line sit outside #page, so what went wrong, or what was just done, stays in
// view when the page underneath is rebuilt or changed.

import { $, clear, h } from './dom.js';

export function showError(error, context) {
  const code = error && error.code ? error.code : 'error';
  const message = error && error.message ? error.message : String(error);
  const box = $('#error');
  clear(box);
  if (context) box.append(h('span', { class: 'error-context', text: `${context}: ` }));
  box.append(h('strong', { class: 'error-code', text: code }), ' ', h('span', { class: 'error-message', text: message }));
  $('#error-bar').hidden = false;
}

export function clearError() {
  clear($('#error'));
  $('#error-bar').hidden = true;
}

let statusTimer = null;

export function announce(text) {
  const box = $('#status');
  box.textContent = text;
  box.dataset.visible = 'true';
  clearTimeout(statusTimer);
  // The message stays readable for a while, then fades; the text itself stays for assistive tech and tests.
  statusTimer = setTimeout(() => { box.dataset.visible = 'false'; }, 8000);
}
