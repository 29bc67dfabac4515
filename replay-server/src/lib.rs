//! The lalb replay server: the transition store, HER look-ahead and look-back relabelling,
//! sampling, rate limiting and snapshots.
//!
//! Not built yet (issue 4). Relabelling will go through `lalb_proto::relabel`, the one function
//! that knows how a goal enters a transition.
