//! Fingerprints of what an evaluation or an episode ran on (a target set, an environment
//! layout, the simulator's settings): FNV-1a, 64 bits, as 16 hex digits. Not cryptographic: it
//! tells two inputs apart, it does not guard against forgery.

use serde::Serialize;

/// FNV-1a (64 bits) over `bytes`, as 16 lower-case hex digits.
pub fn fnv1a_hex(bytes: impl IntoIterator<Item = u8>) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in bytes {
        h ^= u64::from(byte);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// FNV-1a (64 bits) over `value`'s bincode encoding (the wire's integer and float encoding:
/// the exact bits of every float), as 16 lower-case hex digits.
pub fn fingerprint<T: Serialize>(value: &T) -> String {
    let bytes = bincode::serde::encode_to_vec(value, bincode::config::standard())
        .expect("plain settings structs always encode");
    fnv1a_hex(bytes)
}

#[cfg(test)]
mod tests {
    use super::{fingerprint, fnv1a_hex};

    #[test]
    fn matches_the_published_fnv1a_values() {
        // The FNV reference's test vectors for FNV-1a 64.
        assert_eq!(fnv1a_hex([]), "cbf29ce484222325");
        assert_eq!(fnv1a_hex(*b"a"), "af63dc4c8601ec8c");
        assert_eq!(fnv1a_hex(*b"foobar"), "85944171f73967e8");
    }

    #[test]
    fn a_fingerprint_tells_every_float_bit_apart() {
        let a = (1.0f32, 7u32);
        assert_eq!(fingerprint(&a), fingerprint(&(1.0f32, 7u32)));
        assert_ne!(fingerprint(&a), fingerprint(&(1.0f32 + f32::EPSILON, 7u32)));
        assert_ne!(fingerprint(&a), fingerprint(&(1.0f32, 8u32)));
    }
}
