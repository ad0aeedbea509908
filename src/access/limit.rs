//! Per-key token buckets. A bucket holds up to `burst` tokens and refills at `rate` per second; each request
//! takes one. Buckets are keyed by the key's name, so rotating a key (new key, same name) keeps its budget,
//! and a refused request says how long until the next token.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use parking_lot::Mutex;

/// A bucket's shape; `rate == 0` is unlimited.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rate {
    pub per_second: f64,
    pub burst: f64,
}

impl Rate {
    pub const UNLIMITED: Rate = Rate {
        per_second: 0.0,
        burst: 0.0,
    };

    /// `per_second` with the default burst: two seconds' worth, at least one request.
    pub fn per_second(per_second: f64) -> Rate {
        Rate {
            per_second,
            burst: (per_second * 2.0).max(1.0),
        }
    }

    pub fn unlimited(self) -> bool {
        self.per_second <= 0.0
    }
}

struct Bucket {
    tokens: f64,
    updated: Instant,
    rate: Rate,
}

#[derive(Default)]
pub struct Limiter {
    buckets: Mutex<HashMap<String, Bucket>>,
}

impl Limiter {
    /// Takes one token from `name`'s bucket, or says how long until one is there.
    pub fn take(&self, name: &str, rate: Rate, now: Instant) -> Result<(), Duration> {
        if rate.unlimited() {
            return Ok(());
        }
        let mut buckets = self.buckets.lock();
        let bucket = buckets.entry(name.to_owned()).or_insert(Bucket {
            tokens: rate.burst,
            updated: now,
            rate,
        });
        if bucket.rate != rate {
            // The keys file changed this key's limit: start it on the new shape.
            bucket.rate = rate;
            bucket.tokens = bucket.tokens.min(rate.burst);
        }
        let elapsed = now.saturating_duration_since(bucket.updated).as_secs_f64();
        bucket.tokens = (bucket.tokens + elapsed * rate.per_second).min(rate.burst);
        bucket.updated = now;
        if bucket.tokens >= 1.0 {
            bucket.tokens -= 1.0;
            Ok(())
        } else {
            Err(Duration::from_secs_f64(
                (1.0 - bucket.tokens) / rate.per_second,
            ))
        }
    }

    /// Drops the buckets of names no longer configured, so removed keys do not hold memory.
    pub fn retain(&self, keep: impl Fn(&str) -> bool) {
        self.buckets.lock().retain(|name, _| keep(name));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bucket_allows_its_burst_then_refills_at_its_rate() {
        let limiter = Limiter::default();
        let rate = Rate {
            per_second: 2.0,
            burst: 3.0,
        };
        let t0 = Instant::now();
        for _ in 0..3 {
            limiter.take("a", rate, t0).unwrap();
        }
        let wait = limiter.take("a", rate, t0).unwrap_err();
        assert!((wait.as_secs_f64() - 0.5).abs() < 1e-9, "{wait:?}");
        // Another key has its own bucket.
        limiter.take("b", rate, t0).unwrap();
        // Half a second later one token is back, and only one.
        let t1 = t0 + Duration::from_millis(500);
        limiter.take("a", rate, t1).unwrap();
        assert!(limiter.take("a", rate, t1).is_err());
    }

    #[test]
    fn zero_is_unlimited() {
        let limiter = Limiter::default();
        let now = Instant::now();
        for _ in 0..10_000 {
            limiter.take("a", Rate::per_second(0.0), now).unwrap();
        }
        assert_eq!(Rate::per_second(0.2).burst, 1.0);
    }
}
