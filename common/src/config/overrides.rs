//! `--set KEY=VALUE` overrides on a TOML table.

use super::ConfigError;

/// Sets the dotted `KEY` of `item` (`KEY=VALUE`) in `table`. VALUE is read as a
/// TOML value (`16`, `3e-4`, `true`, `"x"`, `[1, 2]`); anything that is not one is
/// taken as a string, so `--set run.task=pen` needs no quotes.
pub(super) fn apply(table: &mut toml::Table, item: &str) -> Result<(), ConfigError> {
    let (key, raw) = item
        .split_once('=')
        .filter(|(key, _)| !key.trim().is_empty())
        .ok_or_else(|| ConfigError::MalformedOverride(item.to_string()))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|part| part.is_empty()) {
        return Err(ConfigError::MalformedOverride(item.to_string()));
    }
    let (last, parents) = parts.split_last().expect("split yields one part");
    let mut current = table;
    for (depth, part) in parents.iter().enumerate() {
        let entry = current
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        current = entry.as_table_mut().ok_or_else(|| ConfigError::NotATable {
            key: key.to_string(),
            prefix: parts[..=depth].join("."),
        })?;
    }
    current.insert(last.to_string(), parse_value(raw.trim()));
    Ok(())
}

fn parse_value(raw: &str) -> toml::Value {
    format!("value = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut table| table.remove("value"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()))
}
