//! Range checks that name the key and the allowed range.

use std::fmt::Display;

use super::ConfigError;

pub(super) fn in_range<T: PartialOrd + Display>(
    key: &str,
    value: T,
    min: T,
    max: T,
) -> Result<(), ConfigError> {
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key: key.to_string(),
            value: value.to_string(),
            allowed: format!("{min} to {max}"),
        })
    }
}

/// A finite float strictly above zero (learning rates, weights, timeouts).
pub(super) fn positive(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key: key.to_string(),
            value: value.to_string(),
            allowed: "a finite number above 0".into(),
        })
    }
}

/// A finite float in the open interval (min, max).
pub(super) fn open_interval(key: &str, value: f64, min: f64, max: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > min && value < max {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key: key.to_string(),
            value: value.to_string(),
            allowed: format!("above {min} and below {max}"),
        })
    }
}
