//! A stroke font for the PNG pictures: printable ASCII as polylines on a small grid, so a
//! rasterised chart carries the same words (axis titles, run names in a legend) as its SVG.
//!
//! A glyph lives in a box 4 units wide: capitals and ascenders from y = 0, the x-height at
//! y = 2, the baseline at y = 6 and descenders down to y = 8 (y grows downward). Each glyph is
//! written as polylines separated by `|`, each point two digits `xy`.

/// Height of a capital, in grid units.
pub(crate) const CAP_UNITS: f32 = 6.0;
/// Width of a glyph's box, in grid units.
pub(crate) const WIDTH_UNITS: f32 = 4.0;

/// The polylines of `c`, or `None` where the font has no glyph for it. Space has none and
/// is drawn as blank.
fn glyph(c: char) -> Option<&'static str> {
    Some(match c {
        'A' => "06 20 46|13 33",
        'B' => "06 00 30 41 42 33 03|33 44 45 36 06",
        'C' => "41 30 10 01 05 16 36 45",
        'D' => "06 00 20 42 44 26 06",
        'E' => "40 00 06 46|03 33",
        'F' => "40 00 06|03 33",
        'G' => "41 30 10 01 05 16 36 45 43 23",
        'H' => "00 06|40 46|03 43",
        'I' => "10 30|20 26|16 36",
        'J' => "40 45 36 16 05",
        'K' => "00 06|40 03 46",
        'L' => "00 06 46",
        'M' => "06 00 23 40 46",
        'N' => "06 00 46 40",
        'O' => "10 30 41 45 36 16 05 01 10",
        'P' => "06 00 30 41 42 33 03",
        'Q' => "10 30 41 45 36 16 05 01 10|24 47",
        'R' => "06 00 30 41 42 33 03|23 46",
        'S' => "41 30 10 01 02 13 33 44 45 36 16 05",
        'T' => "00 40|20 26",
        'U' => "00 05 16 36 45 40",
        'V' => "00 26 40",
        'W' => "00 16 23 36 40",
        'X' => "00 46|40 06",
        'Y' => "00 23 40|23 26",
        'Z' => "00 40 06 46",
        'a' => "12 32 43 46|44 14 05 16 36 44",
        'b' => "00 06|03 12 32 43 45 36 16 05",
        'c' => "43 32 12 03 05 16 36 45",
        'd' => "40 46|43 32 12 03 05 16 36 45",
        'e' => "04 44 43 32 12 03 05 16 36 45",
        'f' => "41 30 20 11 16|02 32",
        'g' => "43 32 12 03 04 15 35 44|42 47 38 18 07",
        'h' => "00 06|03 12 32 43 46",
        'i' => "12 22 26|20 21",
        'j' => "22 27 18 08|20 21",
        'k' => "00 06|32 04 36",
        'l' => "10 20 25 36",
        'm' => "02 06|03 12 23 26|23 32 43 46",
        'n' => "02 06|03 12 32 43 46",
        'o' => "12 32 43 45 36 16 05 03 12",
        'p' => "02 08|03 12 32 43 45 36 16 05",
        'q' => "42 48|43 32 12 03 05 16 36 45",
        'r' => "02 06|04 12 32 43",
        's' => "43 32 12 03 14 34 45 36 16 05",
        't' => "10 15 26 36|02 32",
        'u' => "02 05 16 36 45|42 46",
        'v' => "02 26 42",
        'w' => "02 16 24 36 42",
        'x' => "02 46|42 06",
        'y' => "02 25|42 18 08",
        'z' => "02 42 06 46",
        '0' => "10 30 41 45 36 16 05 01 10|05 41",
        '1' => "11 20 26|16 36",
        '2' => "01 10 30 41 42 06 46",
        '3' => "01 10 30 41 42 33 13|33 44 45 36 16 05",
        '4' => "36 30 04 44",
        '5' => "40 00 02 32 43 45 36 16 05",
        '6' => "41 30 10 01 05 16 36 45 43 32 02",
        '7' => "00 40 26",
        '8' => "10 30 41 42 33 13 02 01 10|13 04 05 16 36 45 44 33",
        '9' => "43 13 02 01 10 30 41 45 36 16 05",
        '-' => "13 33",
        '+' => "03 43|21 25",
        '=' => "02 42|04 44",
        '.' => "15 25 26 16 15",
        ',' => "25 26 17",
        ':' => "21 22|24 25",
        ';' => "21 22|24 26 17",
        '\'' => "20 22",
        '"' => "10 12|30 32",
        '!' => "20 24|25 26",
        '?' => "01 10 30 41 42 23 24|25 26",
        '%' => "06 40|00 10 11 01 00|35 45 46 36 35",
        '/' => "06 40",
        '\\' => "00 46",
        '_' => "07 47",
        '(' => "30 21 25 36",
        ')' => "10 21 25 16",
        '[' => "30 10 16 36",
        ']' => "10 30 36 16",
        '<' => "41 03 45",
        '>' => "01 43 05",
        '*' => "21 25|02 44|42 04",
        '#' => "11 15|31 35|02 42|04 44",
        '&' => "46 02 01 10 20 31 32 04 05 16 26 44",
        '@' => "33 23 13 14 35 32 41 10 01 05 16 46",
        '^' => "02 20 42",
        '~' => "03 12 23 34 43",
        '|' => "20 28",
        '{' => "30 21 22 13 24 25 36",
        '}' => "10 21 22 33 24 25 16",
        '$' => "41 30 10 01 02 13 33 44 45 36 16 05|20 26",
        '`' => "10 21",
        _ => return None,
    })
}

/// The polylines of `c` in grid units (x right, y down from the cap line). A character the
/// font lacks is a box, so a label never loses a character silently; space is nothing.
pub(crate) fn strokes(c: char) -> Vec<Vec<[f32; 2]>> {
    if c == ' ' {
        return Vec::new();
    }
    let Some(spec) = glyph(c) else {
        return vec![vec![
            [0.0, 0.0],
            [4.0, 0.0],
            [4.0, 6.0],
            [0.0, 6.0],
            [0.0, 0.0],
        ]];
    };
    spec.split('|')
        .map(|line| {
            line.split(' ')
                .map(|p| {
                    let d = p.as_bytes();
                    [f32::from(d[0] - b'0'), f32::from(d[1] - b'0')]
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_printable_ascii_character_has_a_glyph_inside_its_box() {
        for c in (0x21u8..0x7f).map(char::from) {
            let spec = glyph(c).unwrap_or_else(|| panic!("no glyph for {c:?}"));
            for p in spec.split('|').flat_map(|l| l.split(' ')) {
                let d = p.as_bytes();
                assert!(
                    d.len() == 2 && d[0].is_ascii_digit() && d[1].is_ascii_digit(),
                    "{c:?}: point {p:?}"
                );
                assert!(
                    f32::from(d[0] - b'0') <= WIDTH_UNITS && d[1] - b'0' <= 8,
                    "{c:?}: {p:?} outside the box"
                );
            }
            assert!(!strokes(c).is_empty(), "{c:?}");
        }
        assert!(strokes(' ').is_empty());
    }

    #[test]
    fn no_two_characters_share_a_glyph() {
        let mut seen = std::collections::HashMap::new();
        for c in (0x21u8..0x7f).map(char::from) {
            if let Some(other) = seen.insert(glyph(c).unwrap(), c) {
                panic!("{c:?} and {other:?} are drawn alike");
            }
        }
    }

    #[test]
    fn a_character_without_a_glyph_is_a_box() {
        let s = strokes('é');
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].first(), s[0].last(), "closed");
        assert_eq!(s[0].len(), 5);
    }
}
