// Forgetting cannot be undone, so it asks first, in the page's one <dialog> (index.html), which a page may
// open but not own.

import { $ } from './dom.js';

/** The shared confirmation dialog; resolves true only for the explicit "Forget" button. */
export function confirmDialog(message, title = 'Forget?') {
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
