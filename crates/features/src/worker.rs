//! The inference thread: two queues (lanes), batching, and the order in which they are served.
//!
//! A robot acts on each answer, so a crop to recognise must not wait behind crops that are only being learned
//! (a tutor teaching flat out, augmented copies, a relabelled backlog). Recognition requests are always taken
//! first and batched only with each other; learning requests run in small chunks, and recognition requests that
//! arrive meanwhile are served between two chunks. A recognition request therefore waits for at most one
//! learning chunk, one RGB-D crop's pass, however much learning work is queued. On the 2-core machines lore
//! targets a batch of two images costs no more per image than a batch of eight, so the small chunks cost
//! learning no throughput there.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::{Receiver, Select, Sender, TryRecvError};
use image::RgbImage;
use tokio::sync::oneshot;

use super::{Embedding, FeatureBackend, FeatureError, InferenceObserver, Shared};

/// Which queue a request waits in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// Answers a caller acts on: classification and observation views.
    Recognition,
    /// Inputs to learning: labelled examples, teaching views, augmented copies, relabelled unknowns.
    Learning,
}

/// Most images of one learning chunk: one RGB-D crop (RGB and normals).
const LEARNING_CHUNK: usize = 2;

pub(crate) type Reply = oneshot::Sender<Result<Vec<Embedding>, FeatureError>>;

pub(crate) struct Request {
    pub images: Vec<RgbImage>,
    pub reply: Reply,
    pub queued_at: Instant,
}

/// The submitting side of both lanes.
pub(crate) struct Senders {
    recognition: Sender<Request>,
    learning: Sender<Request>,
}

impl Senders {
    pub fn lane(&self, lane: Lane) -> &Sender<Request> {
        match lane {
            Lane::Recognition => &self.recognition,
            Lane::Learning => &self.learning,
        }
    }

    /// Requests waiting in both lanes.
    pub fn len(&self) -> usize {
        self.recognition.len() + self.learning.len()
    }
}

pub(crate) struct Receivers {
    recognition: Receiver<Request>,
    learning: Receiver<Request>,
}

impl Receivers {
    fn lane(&self, lane: Lane) -> &Receiver<Request> {
        match lane {
            Lane::Recognition => &self.recognition,
            Lane::Learning => &self.learning,
        }
    }
}

/// Both lanes, each holding up to `capacity` requests.
pub(crate) fn lanes(capacity: usize) -> (Senders, Receivers) {
    let (recognition, recognition_rx) = crossbeam_channel::bounded(capacity);
    let (learning, learning_rx) = crossbeam_channel::bounded(capacity);
    (
        Senders {
            recognition,
            learning,
        },
        Receivers {
            recognition: recognition_rx,
            learning: learning_rx,
        },
    )
}

pub(crate) struct Worker<'a, B> {
    backend: B,
    lanes: Receivers,
    max_batch: usize,
    shared: &'a Shared,
}

impl<'a, B: FeatureBackend> Worker<'a, B> {
    pub fn new(backend: B, lanes: Receivers, max_batch: usize, shared: &'a Shared) -> Self {
        Self {
            backend,
            lanes,
            max_batch,
            shared,
        }
    }

    /// Serves requests until both lanes are closed and drained, so accepted work is always answered before the
    /// thread exits.
    pub fn run(mut self) {
        while let Some((first, lane)) = self.next() {
            match lane {
                Lane::Recognition => self.recognise(first),
                Lane::Learning => self.learn(first),
            }
        }
    }

    /// The next request, recognition first; `None` once both lanes are closed and empty.
    fn next(&self) -> Option<(Request, Lane)> {
        let (recognition, learning) = (&self.lanes.recognition, &self.lanes.learning);
        loop {
            let recognition_closed = match recognition.try_recv() {
                Ok(request) => return Some((request, Lane::Recognition)),
                Err(e) => e == TryRecvError::Disconnected,
            };
            let learning_closed = match learning.try_recv() {
                Ok(request) => return Some((request, Lane::Learning)),
                Err(e) => e == TryRecvError::Disconnected,
            };
            if recognition_closed && learning_closed {
                return None;
            }
            let mut select = Select::new();
            if !recognition_closed {
                select.recv(recognition);
            }
            if !learning_closed {
                select.recv(learning);
            }
            // Wakes when either lane has a request or closes; the loop above then takes it in lane order.
            select.ready();
        }
    }

    /// A recognition batch: `first` and whatever recognition requests wait, up to the batch size.
    fn recognise(&mut self, first: Request) {
        let group = self.gather(first, Lane::Recognition, self.max_batch);
        self.run_group(group, self.max_batch, false);
    }

    /// Learning work in chunks of one crop, serving waiting recognition requests before each chunk.
    fn learn(&mut self, first: Request) {
        let chunk = LEARNING_CHUNK.min(self.max_batch);
        let group = self.gather(first, Lane::Learning, chunk);
        self.run_group(group, chunk, true);
    }

    /// `first` and the requests waiting in `lane` until `images` images are gathered.
    fn gather(&self, first: Request, lane: Lane, images: usize) -> Vec<Request> {
        let rx = self.lanes.lane(lane);
        let mut gathered = first.images.len();
        let mut group = vec![first];
        while gathered < images {
            match rx.try_recv() {
                Ok(request) => {
                    gathered += request.images.len();
                    group.push(request);
                }
                Err(_) => break,
            }
        }
        self.shared
            .queued_images
            .fetch_sub(gathered, Ordering::Relaxed);
        group
    }

    /// Recognition requests waiting now, answered before the next learning chunk.
    fn serve_waiting_recognition(&mut self) {
        while let Ok(request) = self.lanes.recognition.try_recv() {
            self.recognise(request);
        }
    }

    fn observer(&self) -> Option<&Arc<dyn InferenceObserver>> {
        self.shared.observer.get()
    }

    /// Runs a group's images through the backend `chunk` at a time and answers each request in order.
    fn run_group(&mut self, group: Vec<Request>, chunk: usize, yield_to_recognition: bool) {
        let mut counts = Vec::with_capacity(group.len());
        let mut replies = Vec::with_capacity(group.len());
        let mut images = Vec::new();
        let started = Instant::now();
        for request in group {
            if let Some(observer) = self.observer() {
                observer.batch_started(started.saturating_duration_since(request.queued_at));
            }
            counts.push(request.images.len());
            replies.push(request.reply);
            images.extend(request.images);
        }
        let mut outputs = Vec::with_capacity(images.len());
        let mut failure = None;
        for chunk in images.chunks(chunk) {
            if yield_to_recognition {
                self.serve_waiting_recognition();
            }
            let call = Instant::now();
            // A panicking backend would otherwise take the thread down and turn every later request
            // into `Shutdown`; answering this group with an error keeps the service available.
            let backend = &mut self.backend;
            let result =
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| backend.embed(chunk)))
                    .unwrap_or_else(|_| {
                        Err(FeatureError::Runtime("feature backend panicked".to_owned()))
                    });
            if let Some(observer) = self.observer() {
                let ok = matches!(&result, Ok(out) if out.len() == chunk.len());
                observer.backend_call(chunk.len(), call.elapsed(), ok);
            }
            match result {
                Ok(out) if out.len() == chunk.len() => outputs.extend(out),
                Ok(out) => {
                    failure = Some(FeatureError::Runtime(format!(
                        "backend returned {} embeddings for {} images",
                        out.len(),
                        chunk.len()
                    )));
                    break;
                }
                Err(e) => {
                    failure = Some(e);
                    break;
                }
            }
        }
        let mut outputs = outputs.into_iter();
        for (reply, n) in replies.into_iter().zip(counts) {
            let answer = match &failure {
                Some(e) => Err(e.clone()),
                None => Ok(outputs.by_ref().take(n).collect()),
            };
            // The caller may have given up waiting; nothing to do then.
            let _ = reply.send(answer);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use parking_lot::Mutex;

    use super::*;
    use crate::{FeatureService, ModelManifest, ServiceConfig, SyntheticBackend};

    /// A backend slow enough for requests to queue, logging each call's images by their first pixel.
    struct Slow {
        inner: SyntheticBackend,
        calls: Arc<Mutex<Vec<Vec<u8>>>>,
    }

    impl FeatureBackend for Slow {
        fn embed(&mut self, batch: &[RgbImage]) -> Result<Vec<Embedding>, FeatureError> {
            std::thread::sleep(Duration::from_millis(15));
            self.calls
                .lock()
                .push(batch.iter().map(|img| img.get_pixel(0, 0)[0]).collect());
            self.inner.embed(batch)
        }

        fn manifest(&self) -> &ModelManifest {
            self.inner.manifest()
        }
    }

    #[test]
    fn recognition_overtakes_queued_learning_work() {
        let calls = Arc::new(Mutex::new(Vec::new()));
        let service = FeatureService::start(
            Slow {
                inner: SyntheticBackend::new(8).unwrap(),
                calls: calls.clone(),
            },
            ServiceConfig {
                queue_capacity: 8,
                max_batch: 8,
            },
        )
        .unwrap();
        let size = service.manifest().input_size;
        let tagged = move |tag: u8, n: usize| {
            vec![RgbImage::from_pixel(size, size, image::Rgb([tag; 3])); n]
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async {
            let learning = {
                let service = service.clone();
                tokio::spawn(async move { service.embed_in(Lane::Learning, tagged(1, 8)).await })
            };
            tokio::time::sleep(Duration::from_millis(20)).await;
            let recognised = service
                .embed_in(Lane::Recognition, tagged(2, 2))
                .await
                .unwrap();
            assert_eq!(recognised.len(), 2);
            assert_eq!(learning.await.unwrap().unwrap().len(), 8);
        });
        let calls = calls.lock().clone();
        // Learning ran one crop (two images) per call, and the recognition request did not wait for all of it.
        assert!(calls
            .iter()
            .filter(|c| c[0] == 1)
            .all(|c| c.len() <= LEARNING_CHUNK));
        let recognised_at = calls.iter().position(|c| c[0] == 2).unwrap();
        assert!(
            calls[recognised_at + 1..].iter().any(|c| c[0] == 1),
            "learning calls {calls:?} all ran before the recognition request"
        );
        assert_eq!(calls.iter().map(Vec::len).sum::<usize>(), 10);
        service.shutdown();
    }
}
