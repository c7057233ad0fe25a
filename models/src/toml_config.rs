//! Reading configuration files: TOML into a serde struct whose every table denies unknown
//! keys, with an error that says where (line, column, the offending text) and, for a
//! misspelt key, which valid key it most likely meant.

use serde::de::DeserializeOwned;

/// A TOML file that does not parse or does not fit its schema.
#[derive(Debug, thiserror::Error)]
#[error("{source}{hint}")]
pub struct TomlError {
    /// The parser's error: line, column, the line's text and what is wrong.
    pub source: Box<toml::de::Error>,
    /// `"; did you mean `key`?"` for an unknown key close to a valid one, else empty.
    pub hint: String,
}

/// Parses `text` as a `T`.
///
/// ```
/// # use fusekit_models::rd08::Scenario;
/// let err = fusekit_models::toml_config::parse::<Scenario>("enigne = \"ukf\"\n").unwrap_err();
/// assert!(err.to_string().contains("unknown field `enigne`"), "{err}");
/// assert!(err.to_string().ends_with("did you mean `engine`?"), "{err}");
/// ```
pub fn parse<T: DeserializeOwned>(text: &str) -> Result<T, TomlError> {
    toml::from_str(text).map_err(|e| {
        let hint = suggestion(e.message())
            .map(|s| format!("did you mean `{s}`?"))
            .unwrap_or_default();
        TomlError {
            source: Box::new(e),
            hint,
        }
    })
}

/// The valid key nearest to the unknown one in serde's message ``unknown field `k`,
/// expected one of `a`, `b`, …`` (or ``expected `a` ``), when it is close enough to be a
/// typo: an edit distance of at most a third of the key's length (and at least 1).
fn suggestion(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    let (unknown, expected) = rest.split_once('`')?;
    let candidates = expected.split('`').skip(1).step_by(2);
    let (best, distance) = candidates
        .map(|c| (c, strsim::damerau_levenshtein(unknown, c)))
        .min_by_key(|&(_, d)| d)?;
    (distance <= (unknown.chars().count() / 3).max(1)).then(|| best.to_string())
}

#[cfg(test)]
mod tests {
    use super::suggestion;

    #[test]
    fn a_typo_gets_the_nearest_key_and_a_stranger_gets_none() {
        let msg = "unknown field `gate_probabilty`, expected one of `update`, `gate_probability`, `normalization`";
        assert_eq!(suggestion(msg).as_deref(), Some("gate_probability"));
        let msg = "unknown field `sensor`, expected one of `seed`, `sensors`, `pad`";
        assert_eq!(suggestion(msg).as_deref(), Some("sensors"));
        let msg = "unknown field `kind`, expected `max_tries`";
        assert_eq!(suggestion(msg), None);
        let msg = "unknown field `colour`, expected one of `seed`, `engine`";
        assert_eq!(suggestion(msg), None);
        assert_eq!(suggestion("invalid type: string, expected f64"), None);
    }
}
