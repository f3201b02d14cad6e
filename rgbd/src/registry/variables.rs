//! `${VAR}` and `${VAR:-default}` in registry roots.

use std::path::Path;

use super::SHARED_DATA_VAR;

/// Why a root's variables could not be expanded.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub(super) enum VariableError {
    /// A `${` without its `}`.
    #[error("unterminated ${{...}} in {0:?}")]
    Unterminated(String),
    /// A name that is not letters, digits and `_`.
    #[error("bad variable name {var:?} in {spec:?}")]
    BadName {
        /// The name.
        var: String,
        /// The whole root.
        spec: String,
    },
    /// A variable that is not set and has no default.
    #[error("environment variable {0} is not set")]
    Unset(String),
}

/// Expands `${VAR}` and `${VAR:-default}`. `F2M_SHARED_DATA` defaults to
/// `<base>/../shared/data`.
pub(super) fn expand_vars(
    spec: &str,
    base: &Path,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<String, VariableError> {
    let mut out = String::new();
    let mut rest = spec;
    while let Some(start) = rest.find("${") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after
            .find('}')
            .ok_or_else(|| VariableError::Unterminated(spec.to_string()))?;
        let inner = &after[..end];
        let (var, default) = match inner.split_once(":-") {
            Some((v, d)) => (v, Some(d)),
            None => (inner, None),
        };
        if var.is_empty() || !var.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(VariableError::BadName {
                var: var.to_string(),
                spec: spec.to_string(),
            });
        }
        let value = env(var)
            .filter(|v| !v.is_empty())
            .or_else(|| default.map(String::from))
            .or_else(|| {
                (var == SHARED_DATA_VAR).then(|| {
                    base.join("..")
                        .join("shared")
                        .join("data")
                        .display()
                        .to_string()
                })
            })
            .ok_or_else(|| VariableError::Unset(var.to_string()))?;
        out.push_str(&value);
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}
