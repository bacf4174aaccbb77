//! Messages of external dynamics: a process of the user's, in any language, that answers
//! a system's batched step (and, optionally, judges its evaluation episodes) on the keys
//! `ttpi/dynamics/<name>/step` and `ttpi/dynamics/<name>/episode` (see the crate docs
//! for the frames; `python/` in the repository is a client).

use crate::error::{ProtoError, Result};
use crate::limits::Limits;
use crate::message::Array2;

/// A batch of transitions to compute: `states` `rows x state_dim`, `actions`
/// `rows x action_dim`. `batch` numbers the caller's calls (it comes back in the reply
/// and in error messages).
#[derive(Clone, Debug, PartialEq)]
pub struct StepQuery {
    pub batch: u64,
    pub states: Array2,
    pub actions: Array2,
}

/// The answer to a [`StepQuery`]: `next` `rows x state_dim`, `reward` `rows x 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct StepReply {
    pub batch: u64,
    pub next: Array2,
    pub reward: Array2,
}

/// One finished evaluation episode to judge: `states` `(steps + 1) x state_dim` (the
/// initial state first), `actions` `steps x action_dim`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeQuery {
    pub states: Array2,
    pub actions: Array2,
}

/// The verdict on an episode: success, and the system's metric mu for a success.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeReply {
    pub success: bool,
    pub mu: Option<f64>,
}

fn same_rows(what: &str, a: &Array2, b: &Array2, extra: usize) -> Result<()> {
    if a.rows() != b.rows() + extra {
        return Err(ProtoError::Inconsistent(format!(
            "{what}: {} rows against {} (expected {} more)",
            a.rows(),
            b.rows(),
            extra
        )));
    }
    Ok(())
}

impl StepQuery {
    pub(crate) fn validate(&self, limits: &Limits) -> Result<()> {
        self.states.check("states", limits)?;
        self.actions.check("actions", limits)?;
        same_rows("step query states and actions", &self.states, &self.actions, 0)
    }
}

impl StepReply {
    pub(crate) fn validate(&self, limits: &Limits) -> Result<()> {
        self.next.check("next", limits)?;
        self.reward.check("reward", limits)?;
        if self.reward.cols() != 1 {
            return Err(ProtoError::Inconsistent(format!(
                "reward has {} columns, not 1",
                self.reward.cols()
            )));
        }
        same_rows("step reply next and reward", &self.next, &self.reward, 0)
    }
}

impl EpisodeQuery {
    pub(crate) fn validate(&self, limits: &Limits) -> Result<()> {
        self.states.check("states", limits)?;
        self.actions.check("actions", limits)?;
        same_rows("episode states and actions", &self.states, &self.actions, 1)
    }
}

impl EpisodeReply {
    pub(crate) fn validate(&self) -> Result<()> {
        match self.mu {
            Some(m) if !m.is_finite() => Err(ProtoError::Inconsistent(format!("mu = {m} is not finite"))),
            Some(_) if !self.success => Err(ProtoError::Inconsistent("mu given for a failed episode".into())),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode, Message};

    fn arr(rows: usize, cols: usize, f: impl Fn(usize) -> f64) -> Array2 {
        Array2::new(rows, cols, (0..rows * cols).map(f).collect()).unwrap()
    }

    #[test]
    fn step_query_layout_byte_by_byte() {
        // 2 rows, 1 state, 1 action: 12 prefix + 24 header + 4 padding + 32 bulk.
        let q = StepQuery {
            batch: 5,
            states: arr(2, 1, |i| i as f64),
            actions: arr(2, 1, |i| 10.0 + i as f64),
        };
        let b = encode(&Message::StepQuery(q.clone())).unwrap();
        let mut want = vec![0x54, 0x54, 0x50, 0x49, 3, 0, 12, 0, 24, 0, 0, 0];
        want.extend(5u64.to_le_bytes());
        want.extend(2u64.to_le_bytes());
        want.extend(1u32.to_le_bytes());
        want.extend(1u32.to_le_bytes());
        want.extend([0; 4]);
        for v in [0.0f64, 1.0, 10.0, 11.0] {
            want.extend(v.to_le_bytes());
        }
        assert_eq!(b, want);
        assert_eq!(decode(&b).unwrap(), Message::StepQuery(q));
    }

    #[test]
    fn the_four_messages_round_trip() {
        let msgs = [
            Message::StepReply(StepReply {
                batch: 9,
                next: arr(3, 2, |i| i as f64 * 0.5),
                reward: arr(3, 1, |i| -(i as f64)),
            }),
            Message::EpisodeQuery(EpisodeQuery {
                states: arr(4, 2, |i| i as f64),
                actions: arr(3, 1, |i| i as f64),
            }),
            Message::EpisodeReply(EpisodeReply {
                success: true,
                mu: Some(0.75),
            }),
            Message::EpisodeReply(EpisodeReply {
                success: false,
                mu: None,
            }),
        ];
        for m in msgs {
            assert_eq!(decode(&encode(&m).unwrap()).unwrap(), m);
        }
    }

    #[test]
    fn bad_replies_name_their_row() {
        let mut next = vec![0.0; 6];
        next[5] = f64::NAN;
        let r = StepReply {
            batch: 1,
            next: Array2::new(3, 2, next).unwrap(),
            reward: arr(3, 1, |_| 0.0),
        };
        let e = encode(&Message::StepReply(r)).unwrap_err().to_string();
        assert!(
            e.contains("next holds the non-finite value NaN at row 2, column 1"),
            "{e}"
        );
        let r = StepReply {
            batch: 1,
            next: arr(3, 2, |_| 0.0),
            reward: arr(2, 1, |_| 0.0),
        };
        assert!(encode(&Message::StepReply(r))
            .unwrap_err()
            .to_string()
            .contains("3 rows against 2"));
        let r = EpisodeReply {
            success: false,
            mu: Some(1.0),
        };
        assert!(encode(&Message::EpisodeReply(r)).is_err());
    }
}
