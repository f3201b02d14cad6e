//! `${VAR}` and `${VAR:-default}` in registry roots.

use std::path::Path;

use super::SHARED_DATA_VAR;

/// Expands `${VAR}` and `${VAR:-default}`. `F2M_SHARED_DATA` defaults to
/// `<base>/../shared/data`.
pub(super) fn expand_vars(
    spec: &str,
    base: &Path,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = spec;
    while let Some(start) = rest.find("${") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after
            .find('}')
            .ok_or_else(|| format!("unterminated ${{...}} in {spec:?}"))?;
        let inner = &after[..end];
        let (var, default) = match inner.split_once(":-") {
            Some((v, d)) => (v, Some(d)),
            None => (inner, None),
        };
        if var.is_empty() || !var.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(format!("bad variable name {var:?} in {spec:?}"));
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
            .ok_or_else(|| format!("environment variable {var} is not set"))?;
        out.push_str(&value);
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}
