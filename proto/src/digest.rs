//! Fingerprints of what an evaluation ran on (a target set, an environment layout): FNV-1a,
//! 64 bits, as 16 hex digits. Not cryptographic: it tells two inputs apart, it does not
//! guard against forgery.

/// FNV-1a (64 bits) over `bytes`, as 16 lower-case hex digits.
pub fn fnv1a_hex(bytes: impl IntoIterator<Item = u8>) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in bytes {
        h ^= u64::from(byte);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::fnv1a_hex;

    #[test]
    fn matches_the_published_fnv1a_values() {
        // The FNV reference's test vectors for FNV-1a 64.
        assert_eq!(fnv1a_hex([]), "cbf29ce484222325");
        assert_eq!(fnv1a_hex(*b"a"), "af63dc4c8601ec8c");
        assert_eq!(fnv1a_hex(*b"foobar"), "85944171f73967e8");
    }
}
