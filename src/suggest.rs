//! Suggestions for mistaken names: the nearest valid name to one that does not exist (`vel`: did
//! you mean `v`?), and short lists of the valid choices, written for an error message.
//!
//! Owns: the distance between names (Damerau-Levenshtein, case-insensitive), the rule for when a
//! name is near enough to suggest, and the wording of "did you mean" and of a list of choices. It
//! must not know where the names come from: callers pass the candidates (states, params, modes,
//! grid kinds, fields).

/// The candidate nearest to `wrong`, if one is near enough that suggesting it helps: the same
/// name in another case; a name that starts the other (`vel` and `v`, `accel` and `acceleration`);
/// or one within about a third of the name's length in edits (one edit for short names), unless
/// every character differs. Ties go to the earlier candidate.
pub fn nearest<'a, I, S>(wrong: &str, candidates: I) -> Option<&'a str>
where
    I: IntoIterator<Item = &'a S>,
    S: AsRef<str> + ?Sized + 'a,
{
    let w = wrong.to_lowercase();
    if w.is_empty() || w.chars().count() > 64 {
        return None;
    }
    let wl = w.chars().count();
    let mut best: Option<(usize, &'a str)> = None;
    for c in candidates {
        let c = c.as_ref();
        let lc = c.to_lowercase();
        if lc == w && c != wrong {
            return Some(c);
        }
        if lc == w || lc.is_empty() {
            continue;
        }
        let d = distance(&w, &lc);
        let cl = lc.chars().count();
        let prefix = (w.starts_with(&lc) || lc.starts_with(&w)) && wl.min(cl) >= 1 && (lc.len() > 1 || wl <= 3);
        // Near: few edits for the length, and not a different name altogether (`w` is one edit
        // from `p`, and suggesting `p` would help nobody).
        let longest = wl.max(cl);
        let near = d <= (longest / 3).max(1) && d < longest;
        if !(near || prefix) {
            continue;
        }
        // A prefix counts as one edit at most, so `vel` -> `v` beats nothing but an exact typo.
        let score = if prefix { d.min(1) } else { d };
        if best.is_none_or(|(s, _)| score < s) {
            best = Some((score, c));
        }
    }
    best.map(|(_, c)| c)
}

/// "; did you mean `v`?" for the nearest candidate, or nothing.
pub fn did_you_mean<'a, I, S>(wrong: &str, candidates: I) -> String
where
    I: IntoIterator<Item = &'a S>,
    S: AsRef<str> + ?Sized + 'a,
{
    match nearest(wrong, candidates) {
        Some(c) => format!("; did you mean `{c}`?"),
        None => String::new(),
    }
}

/// `said` followed by the nearest valid name and the list of them: "unknown field `point`: did you
/// mean `points`? The fields here are `points`, `name`", or "there is no mode named `snow`; the
/// modes are `dry`, `ice`" when none is near (`said` alone when there are none).
pub fn unknown(said: &str, wrong: &str, valid: &[&str], listed: &str) -> String {
    let list = one_of(valid, 16);
    match nearest(wrong, valid) {
        Some(near) => {
            let mut first = listed.chars();
            let listed: String = first.next().map(|c| c.to_uppercase().chain(first).collect()).unwrap_or_default();
            format!("{said}: did you mean `{near}`? {listed} {list}")
        }
        None if valid.is_empty() => said.to_string(),
        None => format!("{said}; {listed} {list}"),
    }
}

/// The choices as a message lists them: "`dry`, `ice`", or "`a`, `b`, `c` and 9 more" beyond
/// `max` (a long list helps nobody).
pub fn one_of<I, S>(choices: I, max: usize) -> String
where
    I: IntoIterator<Item = S>,
    S: AsRef<str>,
{
    let all: Vec<String> = choices.into_iter().map(|c| format!("`{}`", c.as_ref())).collect();
    if all.len() > max {
        format!("{} and {} more", all[..max].join(", "), all.len() - max)
    } else {
        all.join(", ")
    }
}

/// The optimal-string-alignment distance between two names: insertions, deletions, substitutions
/// and swaps of two neighbouring characters each count one.
fn distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let w = b.len() + 1;
    let mut d = vec![0usize; (a.len() + 1) * w];
    for (i, row) in d.chunks_mut(w).enumerate() {
        row[0] = i;
    }
    for (j, cell) in d.iter_mut().take(w).enumerate() {
        *cell = j;
    }
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            let mut v = (d[(i - 1) * w + j] + 1).min(d[i * w + j - 1] + 1).min(d[(i - 1) * w + j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                v = v.min(d[(i - 2) * w + j - 2] + 1);
            }
            d[i * w + j] = v;
        }
    }
    d[a.len() * w + b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn near_names_are_suggested_and_far_ones_are_not() {
        let acc = ["p", "v", "d", "m", "g", "v0", "Th", "cd", "ci"];
        assert_eq!(nearest("vel", &acc), Some("v"));
        assert_eq!(nearest("th", &acc), Some("Th"));
        assert_eq!(nearest("TH", &acc), Some("Th"));
        assert_eq!(nearest("c_d", &acc), Some("cd"));
        assert_eq!(nearest("w", &acc), None, "one-letter names are all one edit apart");
        assert_eq!(nearest("speed", &acc), None);
        assert_eq!(nearest("temperature", &acc), None);
        assert_eq!(nearest("", &acc), None);
        let modes = ["dry", "ice"];
        assert_eq!(nearest("Ice", &modes), Some("ice"));
        assert_eq!(nearest("dyr", &modes), Some("dry"), "a swap is one edit");
        assert_eq!(nearest("icy", &modes), Some("ice"));
        assert_eq!(nearest("snow", &modes), None);
        let kinds = ["initial", "local", "safe"];
        assert_eq!(nearest("saf", &kinds), Some("safe"));
        assert_eq!(nearest("locale", &kinds), Some("local"));
        assert_eq!(nearest("banana", &kinds), None);
        let fields = ["mode", "state", "u_nom", "next", "cbf"];
        assert_eq!(nearest("states", &fields), Some("state"));
        assert_eq!(nearest("unom", &fields), Some("u_nom"));
        assert_eq!(nearest("speed", &fields), None);
    }

    #[test]
    fn messages_read_as_documented() {
        assert_eq!(did_you_mean("vel", &["p", "v", "d"]), "; did you mean `v`?");
        assert_eq!(did_you_mean("xyz", &["p", "v", "d"]), "");
        assert_eq!(one_of(["dry", "ice"], 8), "`dry`, `ice`");
        let modes = ["dry", "ice"];
        assert_eq!(
            unknown("there is no mode named `Ice`", "Ice", &modes, "the modes are"),
            "there is no mode named `Ice`: did you mean `ice`? The modes are `dry`, `ice`"
        );
        assert_eq!(
            unknown("there is no mode named `snow`", "snow", &modes, "the modes are"),
            "there is no mode named `snow`; the modes are `dry`, `ice`"
        );
        assert_eq!(unknown("no fields", "x", &[], "the fields are"), "no fields");
        assert_eq!(one_of(["a", "b", "c", "d"], 2), "`a`, `b` and 2 more");
        assert_eq!(distance("kitten", "sitting"), 3);
        assert_eq!(distance("ab", "ba"), 1);
        assert_eq!(distance("", "abc"), 3);
    }
}
