//! The distance formats of docs/method.md §4: the space in which distances are clustered,
//! assigned to predictors and compared by the loss.

/// `f(d)`: the transform applied to distances before clustering and comparing them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DistanceFormat {
    /// `f(d) = d`.
    Normal,
    /// `f(d) = ln d`: resolution shifts to near objects.
    Log,
    /// `f(d) = d^2`: resolution shifts to far objects; spans the widest range of anchors.
    Squared,
}

impl DistanceFormat {
    /// Every format, in the order the ablation reports them.
    pub const ALL: [DistanceFormat; 3] = [
        DistanceFormat::Normal,
        DistanceFormat::Log,
        DistanceFormat::Squared,
    ];

    /// `f(d)`, for `d > 0` metres.
    pub fn apply(self, d: f64) -> f64 {
        match self {
            DistanceFormat::Normal => d,
            DistanceFormat::Log => d.ln(),
            DistanceFormat::Squared => d * d,
        }
    }

    /// `f^-1(v)`, back to metres.
    pub fn invert(self, v: f64) -> f64 {
        match self {
            DistanceFormat::Normal => v,
            DistanceFormat::Log => v.exp(),
            DistanceFormat::Squared => v.max(0.0).sqrt(),
        }
    }

    /// The name used on the command line and in `.cfg` files.
    pub fn name(self) -> &'static str {
        match self {
            DistanceFormat::Normal => "normal",
            DistanceFormat::Log => "log",
            DistanceFormat::Squared => "squared",
        }
    }

    /// Parses [`DistanceFormat::name`].
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }
}

impl std::fmt::Display for DistanceFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invert_undoes_apply_and_names_round_trip() {
        for f in DistanceFormat::ALL {
            for d in [0.5, 3.0, 47.25, 120.0] {
                assert!((f.invert(f.apply(d)) - d).abs() < 1e-9 * d, "{f} {d}");
            }
            assert_eq!(DistanceFormat::parse(f.name()), Some(f));
        }
        assert_eq!(DistanceFormat::parse("cubed"), None);
    }
}
