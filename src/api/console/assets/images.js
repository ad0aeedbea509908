// Crops and thumbnails need the key, which an <img src> cannot send, so they are fetched here and shown as
// blob: URLs (the CSP allows blob: images). Fetches are few at a time and lazy where asked, so a long
// unknown queue does not hold up the page's own data calls.

import { h } from './dom.js';
import { showError } from './notices.js';
import { api } from './api.js';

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

export function forgetImage(path) {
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
export function authImage(path, alt, className, { lazy = false } = {}) {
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

/** Revokes every image fetched so far: the next person to sign in must not see the last one's crops. */
export function forgetAllImages() {
  for (const path of Array.from(imageCache.keys())) forgetImage(path);
}
