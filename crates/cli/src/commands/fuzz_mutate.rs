//! The mutation engine of `geoff3d bench fuzz`: turns a seed input into a corrupted variant
//! with stacked byte-level and (for formats with text in them) token-level mutations.
//!
//! Every input is a pure function of (run seed, target name, iteration): nothing carries from
//! one iteration to the next, so any input the fuzzer ever tried is rebuilt by running the same
//! target with the same seed up to that iteration.

use geoff3d_core::rng::{rng_for, splitmix64, Rng, Stage};
use rand_chacha::rand_core::RngCore;

/// Stream of the fuzzer in the seeded-randomness scheme of `geoff3d_core::rng`.
const FUZZ_STAGE: Stage = Stage::Other(9);

/// Most mutations stacked on one input (a power of two: 1, 2, 4 or 8 are drawn).
const MAX_STACK_LOG2: u64 = 4;

/// Bytes of a range that is inserted, duplicated, deleted or overwritten at most: large enough
/// to move whole header fields, small enough to keep an iteration cheap.
const MAX_RANGE: usize = 4096;

/// How far into the input the "near the start" and "near the end" positions reach, at least:
/// headers live at the front (and the zip directory of a `.pth` at the back) of large files
/// whose bulk is payload that parsers read without interpreting.
const EDGE_WINDOW: usize = 1024;

/// The edge windows grow to this fraction of a large input (1/64: the 24 KB pickle and the
/// 18 KB zip directory of the 1.9 MB `.pth` fixtures).
const EDGE_FRACTION: usize = 64;

/// Byte values that sit on the boundaries parsers test: zero, one, sign bits, all ones, ASCII
/// digits and separators.
const INTERESTING_BYTES: [u8; 12] = [
    0, 1, 0x7F, 0x80, 0xFF, 0xFE, b'0', b'9', b' ', b'\n', b',', b'-',
];

/// Replacements for a number in text: the values that break naive numeric code.
const NUMBER_REPLACEMENTS: [&str; 22] = [
    "NaN",
    "nan",
    "inf",
    "-inf",
    "-0",
    "0",
    "-1",
    "",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "4294967295",
    "4294967296",
    "18446744073709551615",
    "99999999999999999999999",
    "9223372036854775807",
    "0x10",
    "1_000",
    "+",
    "é",
    "\u{0663}",
];

/// Characters that separate tokens in the text formats (CSV, PLY and cams headers, XML,
/// JSON, Python dict literals).
const SEPARATORS: &[u8] = b" ,\t\n:;=\"'()[]{}<>/";

/// Seeded source of random choices for one input.
pub struct Dice(Rng);

impl Dice {
    /// The dice of input `iteration` of target `target` in run `seed`.
    pub fn for_input(seed: u64, target: &str, iteration: u64) -> Dice {
        let target_hash = target
            .bytes()
            .fold(0u64, |h, b| splitmix64(h ^ u64::from(b)));
        Dice(rng_for(seed ^ target_hash, FUZZ_STAGE, iteration))
    }

    fn u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `0..n` (`n > 0`; the modulo bias is irrelevant here).
    fn below(&mut self, n: usize) -> usize {
        (self.u64() % n as u64) as usize
    }

    fn coin(&mut self) -> bool {
        self.u64() & 1 == 1
    }

    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }

    /// A position in `0..len` (`len > 0`), half the time near the start or the end, where
    /// headers and directories are.
    fn position(&mut self, len: usize) -> usize {
        let window = EDGE_WINDOW.max(len / EDGE_FRACTION).min(len);
        match self.below(4) {
            0 => self.below(window),
            1 => len - 1 - self.below(window),
            _ => self.below(len),
        }
    }

    /// A range length in `1..=MAX_RANGE`, small ones far more often than large.
    fn range_len(&mut self) -> usize {
        let log = self.below(13);
        1 + self.below((1usize << log).min(MAX_RANGE))
    }
}

/// How a target's inputs may be mutated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputKind {
    /// Byte-level mutations only (LAS/LAZ, pickle).
    Binary,
    /// Byte-level and token-level mutations (text formats, and binary formats with a text
    /// header: PLY, `.npy`, safetensors, JPEG with XMP).
    WithText,
}

/// Input `iteration` of a target: iterations `0..seeds.len()` are the seeds themselves (a
/// parser that stops accepting its real inputs then shows as zero accepted); later ones are a
/// random seed with 1, 2, 4 or 8 stacked mutations.
pub fn input_for(
    seeds: &[Vec<u8>],
    kind: InputKind,
    dice_seed: u64,
    target: &str,
    iteration: u64,
) -> Vec<u8> {
    if let Some(seed) = usize::try_from(iteration).ok().and_then(|i| seeds.get(i)) {
        return seed.clone();
    }
    let mut dice = Dice::for_input(dice_seed, target, iteration);
    let mut input = dice.pick(seeds).clone();
    let stacked = 1usize << dice.below(MAX_STACK_LOG2 as usize);
    for _ in 0..stacked {
        if kind == InputKind::WithText && dice.coin() {
            mutate_tokens(&mut dice, &mut input, seeds);
        } else {
            mutate_bytes(&mut dice, &mut input, seeds);
        }
    }
    input
}

/// One byte-level mutation.
fn mutate_bytes(dice: &mut Dice, input: &mut Vec<u8>, seeds: &[Vec<u8>]) {
    if input.is_empty() {
        insert_random(dice, input);
        return;
    }
    match dice.below(10) {
        0 => flip_bit(dice, input),
        1 => set_interesting_byte(dice, input),
        2 => set_interesting_word(dice, input),
        3 => add_small_delta(dice, input),
        4 => overwrite_run(dice, input),
        5 => truncate(dice, input),
        6 => insert_random(dice, input),
        7 => duplicate_range(dice, input),
        8 => delete_range(dice, input),
        _ => splice(dice, input, seeds),
    }
}

fn flip_bit(dice: &mut Dice, input: &mut [u8]) {
    let at = dice.position(input.len());
    input[at] ^= 1 << dice.below(8);
}

fn set_interesting_byte(dice: &mut Dice, input: &mut [u8]) {
    let at = dice.position(input.len());
    input[at] = *dice.pick(&INTERESTING_BYTES);
}

/// Values of length and count fields that parsers must check before trusting: zero, the
/// input's own length and its neighbours, the edges of every integer width, and the bit
/// patterns of NaN, infinities and the largest floats.
fn interesting_words(len: usize) -> [u64; 24] {
    let len = len as u64;
    [
        0,
        1,
        2,
        len,
        len.wrapping_sub(1),
        len + 1,
        0x7F,
        0x80,
        0xFF,
        0x100,
        0x7FFF,
        0x8000,
        0xFFFF,
        0x1_0000,
        0x7FFF_FFFF,
        0x8000_0000,
        0xFFFF_FFFF,
        1 << 32,
        i64::MAX as u64,
        u64::MAX,
        u64::from(f32::NAN.to_bits()),
        u64::from(f32::INFINITY.to_bits()),
        f64::NAN.to_bits(),
        f64::MAX.to_bits(),
    ]
}

/// Overwrites 2, 4 or 8 bytes with an interesting value, little or big endian.
fn set_interesting_word(dice: &mut Dice, input: &mut [u8]) {
    let value = *dice.pick(&interesting_words(input.len()));
    let width = *dice.pick(&[2usize, 4, 8]);
    let word = if dice.coin() {
        value.to_le_bytes()[..width].to_vec()
    } else {
        value.to_be_bytes()[8 - width..].to_vec()
    };
    let at = dice.position(input.len());
    let end = (at + word.len()).min(input.len());
    input[at..end].copy_from_slice(&word[..end - at]);
}

/// Adds or subtracts a small amount to one byte: moves a length or count field off by a few.
fn add_small_delta(dice: &mut Dice, input: &mut [u8]) {
    let at = dice.position(input.len());
    let delta = 1 + dice.below(35) as u8;
    input[at] = if dice.coin() {
        input[at].wrapping_add(delta)
    } else {
        input[at].wrapping_sub(delta)
    };
}

/// Overwrites a run with random bytes or with one repeated byte.
fn overwrite_run(dice: &mut Dice, input: &mut [u8]) {
    let at = dice.position(input.len());
    let end = (at + dice.range_len()).min(input.len());
    if dice.coin() {
        let fill = *dice.pick(&INTERESTING_BYTES);
        input[at..end].fill(fill);
    } else {
        for b in &mut input[at..end] {
            *b = dice.u64() as u8;
        }
    }
}

fn truncate(dice: &mut Dice, input: &mut Vec<u8>) {
    let at = dice.position(input.len());
    input.truncate(at);
}

fn insert_random(dice: &mut Dice, input: &mut Vec<u8>) {
    let at = dice.below(input.len() + 1);
    let n = 1 + dice.below(64);
    let bytes: Vec<u8> = (0..n).map(|_| dice.u64() as u8).collect();
    input.splice(at..at, bytes);
}

fn duplicate_range(dice: &mut Dice, input: &mut Vec<u8>) {
    let from = dice.position(input.len());
    let end = (from + dice.range_len()).min(input.len());
    let copy = input[from..end].to_vec();
    let to = dice.below(input.len() + 1);
    input.splice(to..to, copy);
}

fn delete_range(dice: &mut Dice, input: &mut Vec<u8>) {
    let from = dice.position(input.len());
    let end = (from + dice.range_len()).min(input.len());
    input.drain(from..end);
}

/// Joins a prefix of this input with a suffix of another seed, or overwrites a range with
/// the bytes at the same place in another seed.
fn splice(dice: &mut Dice, input: &mut Vec<u8>, seeds: &[Vec<u8>]) {
    let other = dice.pick(seeds);
    if other.is_empty() {
        return;
    }
    let at = dice.position(input.len());
    if dice.coin() {
        let from = dice.below(other.len());
        input.truncate(at);
        input.extend_from_slice(&other[from..]);
    } else {
        let end = (at + dice.range_len()).min(input.len()).min(other.len());
        if at < end {
            input[at..end].copy_from_slice(&other[at..end]);
        }
    }
}

/// One token-level mutation: a number replaced by a hostile value, a separator deleted or
/// inserted, or a line duplicated, deleted or swapped.
fn mutate_tokens(dice: &mut Dice, input: &mut Vec<u8>, seeds: &[Vec<u8>]) {
    match dice.below(6) {
        0 | 1 => replace_number(dice, input),
        2 => delete_separator(dice, input),
        3 => insert_separator(dice, input),
        4 => duplicate_line(dice, input),
        _ => delete_or_swap_line(dice, input, seeds),
    }
}

/// Byte ranges of the numbers in `input`: maximal runs of digits, signs, points and exponent
/// letters that hold at least one digit.
fn number_spans(input: &[u8]) -> Vec<(usize, usize)> {
    let numeric = |b: u8| b.is_ascii_digit() || matches!(b, b'.' | b'+' | b'-' | b'e' | b'E');
    let mut spans = Vec::new();
    let mut i = 0;
    while i < input.len() {
        if !numeric(input[i]) {
            i += 1;
            continue;
        }
        let start = i;
        while i < input.len() && numeric(input[i]) {
            i += 1;
        }
        if input[start..i].iter().any(u8::is_ascii_digit) {
            spans.push((start, i));
        }
    }
    spans
}

fn replace_number(dice: &mut Dice, input: &mut Vec<u8>) {
    let spans = number_spans(input);
    if spans.is_empty() {
        return;
    }
    let (start, end) = *dice.pick(&spans);
    let value = dice.pick(&NUMBER_REPLACEMENTS).as_bytes().to_vec();
    input.splice(start..end, value);
}

fn delete_separator(dice: &mut Dice, input: &mut Vec<u8>) {
    let at: Vec<usize> = (0..input.len())
        .filter(|&i| SEPARATORS.contains(&input[i]))
        .collect();
    if !at.is_empty() {
        input.remove(*dice.pick(&at));
    }
}

fn insert_separator(dice: &mut Dice, input: &mut Vec<u8>) {
    let at = dice.below(input.len() + 1);
    input.insert(at, *dice.pick(SEPARATORS));
}

/// Line ranges of `input`, each with its newline.
fn line_spans(input: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut start = 0;
    for (i, &b) in input.iter().enumerate() {
        if b == b'\n' {
            spans.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < input.len() {
        spans.push((start, input.len()));
    }
    spans
}

fn duplicate_line(dice: &mut Dice, input: &mut Vec<u8>) {
    let lines = line_spans(input);
    if lines.is_empty() {
        return;
    }
    let (start, end) = *dice.pick(&lines);
    let copies = 1 + dice.below(3);
    let line = input[start..end].repeat(copies);
    input.splice(end..end, line);
}

/// Deletes a line, swaps two lines, or replaces a line by one of another seed.
fn delete_or_swap_line(dice: &mut Dice, input: &mut Vec<u8>, seeds: &[Vec<u8>]) {
    let lines = line_spans(input);
    if lines.is_empty() {
        return;
    }
    let (start, end) = *dice.pick(&lines);
    match dice.below(3) {
        0 => {
            input.drain(start..end);
        }
        1 => {
            let (a, b) = *dice.pick(&lines);
            if (a, b) == (start, end) {
                return;
            }
            let (first, second) = if a < start {
                ((a, b), (start, end))
            } else {
                ((start, end), (a, b))
            };
            let mut swapped = input[..first.0].to_vec();
            swapped.extend_from_slice(&input[second.0..second.1]);
            swapped.extend_from_slice(&input[first.1..second.0]);
            swapped.extend_from_slice(&input[first.0..first.1]);
            swapped.extend_from_slice(&input[second.1..]);
            *input = swapped;
        }
        _ => {
            let other = dice.pick(seeds);
            let other_lines = line_spans(other);
            if !other_lines.is_empty() {
                let (a, b) = *dice.pick(&other_lines);
                input.splice(start..end, other[a..b].to_vec());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seeds() -> Vec<Vec<u8>> {
        vec![
            b"ply\nformat ascii 1.0\nelement vertex 2\nend_header\n1 2 3\n4 5 6\n".to_vec(),
            vec![0u8; 300],
        ]
    }

    #[test]
    fn inputs_are_reproducible_and_seeds_come_first() {
        let s = seeds();
        assert_eq!(input_for(&s, InputKind::WithText, 7, "ply", 0), s[0]);
        assert_eq!(input_for(&s, InputKind::WithText, 7, "ply", 1), s[1]);
        for i in 2..200 {
            let a = input_for(&s, InputKind::WithText, 7, "ply", i);
            assert_eq!(a, input_for(&s, InputKind::WithText, 7, "ply", i));
        }
        let differ = (2..200)
            .filter(|&i| {
                input_for(&s, InputKind::Binary, 7, "ply", i)
                    != input_for(&s, InputKind::Binary, 8, "ply", i)
            })
            .count();
        assert!(differ > 150, "{differ}");
    }

    #[test]
    fn mutations_change_most_inputs_and_never_fail() {
        let s = seeds();
        let changed = (2..2000)
            .filter(|&i| {
                let m = input_for(&s, InputKind::WithText, 1, "t", i);
                m != s[0] && m != s[1]
            })
            .count();
        assert!(changed > 1800, "{changed}");
    }

    #[test]
    fn finds_numbers_and_lines() {
        assert_eq!(number_spans(b"a 1.5e3, -2 x e"), vec![(2, 7), (9, 11)]);
        assert_eq!(line_spans(b"a\nbc\nd"), vec![(0, 2), (2, 5), (5, 6)]);
    }
}
