//! Training in one process. [`embedded`] runs every role (actors, replay server, learner) over
//! one Zenoh session with no router, as `lalb train` does; [`sync`] runs the paper's
//! Algorithm 1 step by step on one thread, deterministic for a seed, as `lalb train --sync`
//! does. Both write the run directory of `lalb_run` and print nothing: they tell their caller
//! what happens through [`embedded::Observer`] and [`sync::SyncEpisode`].

pub mod embedded;
pub mod error;
pub mod request;
pub mod sync;

pub use embedded::{Embedded, Listen, Observer, Started, Tick};
pub use error::TrainError;
pub use request::{Request, Resolved};
pub use sync::SyncEpisode;
