//! Mutations for the fuzz tests of the decoders at process boundaries (config files here,
//! a ground station's request bodies in the ground link): bytes replaced, inserted or cut.

/// Apply `edits` — (position, kind, character) — to `input`: kind % 3 replaces, inserts or
/// removes at position % len, with characters from `alphabet` (the ones that matter to the
/// format being fuzzed).
pub fn mutate(input: &[u8], edits: &[(usize, u8, u8)], alphabet: &[u8]) -> Vec<u8> {
    let mut b = input.to_vec();
    for &(at, what, c) in edits {
        if b.is_empty() || alphabet.is_empty() {
            break;
        }
        let i = at % b.len();
        let c = alphabet[c as usize % alphabet.len()];
        match what % 3 {
            0 => b[i] = c,
            1 => b.insert(i, c),
            _ => {
                b.remove(i);
            }
        }
    }
    b
}
