// Live events come in bursts (one labelled crop moves several counters at once); pages refresh through
// `coalesced` so a burst costs one fetch at a time rather than one per event.

import { showError } from './notices.js';

export const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

/**
 * Wraps a refresh so that events arriving in a burst cause one fetch at a time: a call while one runs
 * marks it pending, and it runs once more afterwards. Errors go to the error area.
 */
export function coalesced(fn, minGapMs = 400) {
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
