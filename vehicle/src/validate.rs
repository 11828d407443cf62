//! Field validation shared by every config type (vehicles, gains, scenarios).

use thiserror::Error;

/// A value in a config that cannot be used, named by its dotted field path.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field}: {reason}")]
pub struct FieldError {
    /// Dotted path of the field, e.g. `gains.kp` or `disturbances.wind_mean_ned_m_s[0]`.
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Prefix the field path with `parent.` (for nested structs).
    pub fn within(mut self, parent: &str) -> Self {
        if self.field.is_empty() {
            self.field = parent.to_string();
        } else if !parent.is_empty() {
            self.field = format!("{parent}.{}", self.field);
        }
        self
    }
}

/// Refuse a non-finite value.
pub fn finite(field: &str, value: f64) -> Result<f64, FieldError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(FieldError::new(
            field,
            format!("must be a finite number, got {value}"),
        ))
    }
}

/// Refuse a value outside the closed range `[lo, hi]` (and NaN).
pub fn in_range(field: &str, value: f64, lo: f64, hi: f64) -> Result<f64, FieldError> {
    finite(field, value)?;
    if value < lo || value > hi {
        return Err(FieldError::new(
            field,
            format!("must be in [{lo}, {hi}], got {value}"),
        ));
    }
    Ok(value)
}

/// Refuse a value outside the half-open range `(lo, hi]` (and NaN): for gains that must be
/// strictly positive.
pub fn positive_up_to(field: &str, value: f64, hi: f64) -> Result<f64, FieldError> {
    finite(field, value)?;
    if value <= 0.0 || value > hi {
        return Err(FieldError::new(
            field,
            format!("must be in (0, {hi}], got {value}"),
        ));
    }
    Ok(value)
}

/// Refuse a vector with any non-finite component.
pub fn finite3(field: &str, v: [f64; 3]) -> Result<[f64; 3], FieldError> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *x)?;
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_nan_and_names_field() {
        let e = in_range("gains.kp", f64::NAN, 0.0, 1.0).unwrap_err();
        assert_eq!(e.field, "gains.kp");
        assert!(e.to_string().contains("finite"));
        let e = positive_up_to("k", 0.0, 10.0).unwrap_err();
        assert!(e.to_string().contains("(0, 10]"));
        assert_eq!(in_range("x", 0.5, 0.0, 1.0), Ok(0.5));
        assert_eq!(
            finite3("w", [1.0, f64::INFINITY, 0.0]).unwrap_err().field,
            "w[1]"
        );
        assert_eq!(
            FieldError::new("kp", "bad").within("gains").field,
            "gains.kp"
        );
    }
}
