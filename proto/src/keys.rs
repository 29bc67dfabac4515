//! Every Zenoh key expression lalb uses, in one place. All live under `lalb/<run>/`, so several
//! runs can share one router without seeing each other's traffic.
//!
//! | key | who declares it | what travels |
//! |---|---|---|
//! | `lalb/<run>/episodes/<actor>` | the replay server's queryable | one finished [`Episode`](crate::Episode) per query → an empty reply once stored, or a [`refusal`] error reply; any other error reply is no answer, and the actor sends it again |
//! | `lalb/<run>/sample` | the replay server's queryable | a [`SampleRequest`](crate::SampleRequest) → a [`Batch`](crate::Batch), or a [`SampleWait`](crate::SampleWait) error reply |
//! | `lalb/<run>/admit` | the replay server's queryable | empty → start the next episode; a [`SampleWait`](crate::SampleWait) error reply → wait |
//! | `lalb/<run>/policy` | the learner publishes | [`PolicyWeights`](crate::PolicyWeights), each with its policy version |
//! | `lalb/<run>/policy/latest` | the learner's queryable | the newest weights, for a late-joining actor |
//! | `lalb/<run>/eval/<actor>` | each actor's queryable | an [`EvalRequest`](crate::EvalRequest) → an [`EvalReply`](crate::EvalReply) stream, or an error reply naming why not |
//! | `lalb/<run>/actor-id` | the replay server's queryable | an actor's Zenoh session id (text) → the actor id it is to use (text), for actors started with `--id auto` |
//! | `lalb/<run>/alive/<role>/<id>` | every role, a liveliness token | presence |
//! | `lalb/<run>/alive/eval-asker/<asker>` | `lalb eval --cluster`, a liveliness token | its shares are wanted; the actors drop them once it goes |

/// Why a name cannot be one chunk of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("{what} is empty; it must be one key-expression chunk such as \"run-1\"")]
    Empty { what: &'static str },
    #[error(
        "{what} {value:?} contains {found:?}; a key-expression chunk may not contain / * $ ? # or whitespace"
    )]
    Reserved {
        what: &'static str,
        value: String,
        found: char,
    },
}

/// Checks that `value` can be one chunk of a key expression (no separators, wildcards or
/// selector characters), naming `what` in the error.
pub fn check_chunk(what: &'static str, value: &str) -> Result<(), KeyError> {
    if value.is_empty() {
        return Err(KeyError::Empty { what });
    }
    if let Some(found) = value
        .chars()
        .find(|c| matches!(c, '/' | '*' | '$' | '?' | '#') || c.is_whitespace())
    {
        return Err(KeyError::Reserved {
            what,
            value: value.to_owned(),
            found,
        });
    }
    Ok(())
}

/// The roles that hold a liveliness token.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Actor,
    Replay,
    Learner,
    /// A `lalb eval --cluster` waiting for its answers: while its token lives, the actors run
    /// its shares; once it goes, they drop what is left of them.
    EvalAsker,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Actor => "actor",
            Role::Replay => "replay",
            Role::Learner => "learner",
            Role::EvalAsker => "eval-asker",
        }
    }
}

/// Where an actor delivers its episodes.
pub fn episodes(run: &str, actor: u32) -> String {
    format!("lalb/{run}/episodes/{actor}")
}

/// Every actor's episodes: the replay server's queryable.
pub fn all_episodes(run: &str) -> String {
    format!("lalb/{run}/episodes/*")
}

/// How an error reply to an episode delivery begins when the replay server refused the
/// episode (`refused <reason>: <detail>`); any other error reply (Zenoh's own timeout) means
/// no answer, and the actor sends the episode again.
pub const REFUSED: &str = "refused ";

/// The text of the replay server's refusal of a delivered episode.
pub fn refusal(reason: &str, detail: &str) -> String {
    format!("{REFUSED}{reason}: {detail}")
}

/// The actor id in an episodes key, if the key is one.
pub fn episodes_sender(key: &str) -> Option<&str> {
    key.rsplit_once("/episodes/").map(|(_, id)| id)
}

/// The replay server's sample queryable.
pub fn sample(run: &str) -> String {
    format!("lalb/{run}/sample")
}

/// The replay server's queryable that tells an actor whether to start its next episode now
/// (an empty reply) or wait (a [`SampleWait`](crate::SampleWait) error reply): the insert side
/// of the rate limiter.
pub fn admit(run: &str) -> String {
    format!("lalb/{run}/admit")
}

/// Where the learner publishes policy weights.
pub fn policy(run: &str) -> String {
    format!("lalb/{run}/policy")
}

/// The learner's queryable for the newest policy weights.
pub fn latest_policy(run: &str) -> String {
    format!("lalb/{run}/policy/latest")
}

/// An actor's evaluation queryable.
pub fn eval(run: &str, actor: u32) -> String {
    format!("lalb/{run}/eval/{actor}")
}

/// The replay server's queryable that hands out actor ids to actors started without one
/// (`lalb actor --id auto`, as `docker compose up --scale actor=N` starts them).
pub fn actor_ids(run: &str) -> String {
    format!("lalb/{run}/actor-id")
}

/// One process's liveliness token.
pub fn alive(run: &str, role: Role, id: &str) -> String {
    format!("lalb/{run}/alive/{}/{id}", role.as_str())
}

/// Every liveliness token of one role: what a liveliness query for present actors asks.
pub fn all_alive(run: &str, role: Role) -> String {
    format!("lalb/{run}/alive/{}/*", role.as_str())
}

/// The id in a liveliness key of `role`, if the key is one.
pub fn alive_id(key: &str, role: Role) -> Option<&str> {
    key.rsplit_once(&format!("/alive/{}/", role.as_str()))
        .map(|(_, id)| id)
        .filter(|id| !id.is_empty() && !id.contains('/'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_refuse_separators_and_wildcards_by_name() {
        assert!(check_chunk("run id", "paper-1").is_ok());
        assert_eq!(
            check_chunk("run id", ""),
            Err(KeyError::Empty { what: "run id" })
        );
        for bad in ["a/b", "a*", "x$y", "q?", "h#", "sp ace"] {
            let err = check_chunk("run id", bad).unwrap_err();
            assert!(err.to_string().contains(bad), "{err}");
        }
    }

    #[test]
    fn keys_nest_under_the_run() {
        assert_eq!(episodes("r", 3), "lalb/r/episodes/3");
        assert_eq!(episodes_sender(&episodes("r", 3)), Some("3"));
        assert_eq!(all_episodes("r"), "lalb/r/episodes/*");
        assert_eq!(alive("r", Role::Learner, "0"), "lalb/r/alive/learner/0");
        assert!(latest_policy("r").starts_with(&policy("r")));
        assert_eq!(eval("r", 2), "lalb/r/eval/2");
        assert_eq!(all_alive("r", Role::Actor), "lalb/r/alive/actor/*");
        assert_eq!(
            alive_id(&alive("r", Role::Actor, "7"), Role::Actor),
            Some("7")
        );
        assert_eq!(alive_id(&alive("r", Role::Learner, "0"), Role::Actor), None);
        let asker = alive("r", Role::EvalAsker, "8f3a0c1d");
        assert_eq!(asker, "lalb/r/alive/eval-asker/8f3a0c1d");
        assert_eq!(alive_id(&asker, Role::EvalAsker), Some("8f3a0c1d"));
        assert_eq!(alive_id(&asker, Role::Actor), None);
    }
}
