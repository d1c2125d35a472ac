//! What to tell someone whose id names nothing: an automaton id is 24 hexadecimal digits (the
//! content id of its spec), a job id is `j` and 20; a job's id used where an automaton's is wanted
//! (or the reverse) is recognised, and the id that was meant is named.
//!
//! Owns: the shapes of the two kinds of id and these hints, in words both shells print. It must
//! not decide statuses or routes: the shells add those.

use crate::store::{Store, StoreError};

/// Whether `id` has the shape of an automaton id: 24 lower-case hexadecimal digits.
pub fn looks_like_automaton_id(id: &str) -> bool {
    id.len() == 24 && id.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// Whether `id` has the shape of a job id: `j` and 20 lower-case hexadecimal digits.
pub fn looks_like_job_id(id: &str) -> bool {
    id.len() == 21
        && id.starts_with('j')
        && id.bytes().skip(1).all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// What follows "there is no automaton ID" (empty when the id has an automaton id's shape and is
/// simply unknown): the automaton of a job when `id` is a job's id, else what an automaton id looks
/// like.
pub async fn automaton_hint(store: &Store, id: &str) -> Result<String, StoreError> {
    if looks_like_job_id(id) {
        return Ok(match store.job(id).await? {
            Some(job) => format!(": `{id}` is the id of a job, whose automaton is `{}`", job.automaton_id),
            None => format!(": `{id}` looks like a job id; an automaton id is 24 hexadecimal digits"),
        });
    }
    if looks_like_automaton_id(id) {
        return Ok(String::new());
    }
    Ok(" (an automaton id is 24 hexadecimal digits: the `id` that submitting its spec answered)".into())
}

/// What follows "there is no job ID": the job of an automaton when `id` is an automaton's id, else
/// what a job id looks like.
pub async fn job_hint(store: &Store, id: &str) -> Result<String, StoreError> {
    if looks_like_automaton_id(id) {
        if store.automaton(id).await?.is_some() {
            let job = store.job_for_automaton(id).await?;
            return Ok(match job {
                Some(job) => format!(": `{id}` is the id of an automaton, whose job is `{}`", job.id),
                None => format!(": `{id}` is the id of an automaton, which has no job"),
            });
        }
        return Ok(format!(": `{id}` looks like an automaton id; a job id is `j` and 20 hexadecimal digits"));
    }
    if looks_like_job_id(id) {
        return Ok(String::new());
    }
    Ok(" (a job id is `j` and 20 hexadecimal digits: the `job_id` that submitting a spec answered)".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_two_kinds_of_id_are_told_apart_by_their_shape() {
        assert!(looks_like_automaton_id("bfe383c9328901b492e208ae"));
        assert!(!looks_like_automaton_id("jf0ea6ba1c101247fe903"));
        assert!(!looks_like_automaton_id("BFE383C9328901B492E208AE"));
        assert!(looks_like_job_id("jf0ea6ba1c101247fe903"));
        assert!(!looks_like_job_id("bfe383c9328901b492e208ae"));
        assert!(!looks_like_job_id("jnothing"));
        assert!(!looks_like_job_id("null"));
    }
}
