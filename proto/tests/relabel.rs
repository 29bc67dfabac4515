//! Properties of `relabel`, the one place that knows how a goal enters a transition.

use lalb_proto::layout::{S2, S5, goal_of};
use lalb_proto::reward::{goal_reward, goal_terms};
use lalb_proto::{OBS_DIM, Obs, RewardParams, StepFlags, relabel};
use proptest::prelude::*;

fn obs_strategy() -> impl Strategy<Value = Obs> {
    proptest::collection::vec(-5.0f32..5.0, OBS_DIM).prop_map(|v| v.try_into().unwrap())
}

fn flags_strategy() -> impl Strategy<Value = StepFlags> {
    (any::<bool>(), any::<bool>(), 0u8..=12).prop_map(|(o, c, l)| StepFlags {
        out_of_bounds: o,
        collision: c,
        legs_on_ground: l,
    })
}

proptest! {
    /// The simulator makes its transitions with `relabel`; relabelling one with its own goal
    /// must give back exactly the same bits.
    #[test]
    fn own_goal_reproduces_the_original_exactly(
        raw in obs_strategy(), raw_next in obs_strategy(), gf in -600.0f32..100.0,
        flags in flags_strategy(), gx in -4.0f32..4.0, gy in -4.0f32..4.0,
    ) {
        let p = RewardParams::default();
        let original = relabel(&p, &raw, &raw_next, gf, flags, [gx, gy]);
        let again = relabel(&p, &original.obs, &original.next_obs, gf, flags, [gx, gy]);
        prop_assert_eq!(original.obs.map(f32::to_bits), again.obs.map(f32::to_bits));
        prop_assert_eq!(original.next_obs.map(f32::to_bits), again.next_obs.map(f32::to_bits));
        prop_assert_eq!(original.reward.to_bits(), again.reward.to_bits());
        prop_assert_eq!(original.mask.to_bits(), again.mask.to_bits());
    }

    /// Only s2 changes; the reward differs from the goal-free part by R4 + R5 alone.
    #[test]
    fn relabelling_touches_only_the_goal_offset(
        raw in obs_strategy(), raw_next in obs_strategy(), gf in -600.0f32..100.0,
        flags in flags_strategy(), gx in -4.0f32..4.0, gy in -4.0f32..4.0,
    ) {
        let p = RewardParams::default();
        let r = relabel(&p, &raw, &raw_next, gf, flags, [gx, gy]);
        for i in (0..OBS_DIM).filter(|i| !S2.contains(i)) {
            prop_assert_eq!(r.obs[i].to_bits(), raw[i].to_bits());
            prop_assert_eq!(r.next_obs[i].to_bits(), raw_next[i].to_bits());
        }
        let g = goal_of(&r.obs);
        prop_assert!((g[0] - gx).abs() < 1e-5 && (g[1] - gy).abs() < 1e-5);
        let (x, y) = (raw_next[S5.start], raw_next[S5.start + 1]);
        let d = ((gx - x).powi(2) + (gy - y).powi(2)).sqrt();
        if r.terms.reached {
            prop_assert!(d <= p.success_radius_m + 1e-5);
        } else {
            prop_assert!(d >= p.success_radius_m - 1e-5);
        }
        prop_assert_eq!(r.mask == 0.0, r.terms.reached || flags.out_of_bounds);
        prop_assert!((r.reward - (gf + r.terms.r4 + r.terms.r5)).abs() <= 1e-3 * (1.0 + gf.abs()));
    }

    /// The replay buffer stores one copy of the observations and asks `goal_reward` for the
    /// reward; it must be the reward read from s2 after relabelling, bit for bit.
    #[test]
    fn goal_reward_is_the_reward_read_from_s2(
        raw in obs_strategy(), raw_next in obs_strategy(), gf in -600.0f32..100.0,
        flags in flags_strategy(), gx in -4.0f32..4.0, gy in -4.0f32..4.0,
    ) {
        let p = RewardParams::default();
        let r = relabel(&p, &raw, &raw_next, gf, flags, [gx, gy]);
        let direct = goal_reward(&p, &raw, &raw_next, gf, flags, [gx, gy]);
        let from_s2 = goal_terms(&p, &r.obs, &r.next_obs);
        prop_assert_eq!(direct.terms, from_s2);
        prop_assert_eq!(direct.reward.to_bits(), (gf + (from_s2.r4 + from_s2.r5)).to_bits());
        prop_assert_eq!(direct.mask.to_bits(), r.mask.to_bits());
    }
}
