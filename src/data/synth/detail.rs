//! Which of the generator's richer scene details a dataset draws. Each is off by default, so
//! that a dataset written without them is the one the generator always wrote; each can be
//! switched on alone, so that what it does to a model's transfer to real frames is measurable.

/// The scene details that are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SceneDetail {
    /// Sun shadows of every object on the ground, and contact shadows under cars.
    pub shadows: bool,
    /// Noise textures on walls, foliage, bark and poles.
    pub textures: bool,
    /// Hedges, fences and low walls along the pavements.
    pub boundaries: bool,
}

/// The switch of one detail in a [`SceneDetail`].
type Switch = fn(&mut SceneDetail) -> &mut bool;

impl SceneDetail {
    /// The names lists use, with the switch of each.
    const NAMED: [(&'static str, Switch); 3] = [
        ("shadows", |d| &mut d.shadows),
        ("textures", |d| &mut d.textures),
        ("boundaries", |d| &mut d.boundaries),
    ];

    /// Every detail.
    pub fn all() -> Self {
        Self {
            shadows: true,
            textures: true,
            boundaries: true,
        }
    }

    /// Whether any detail is on.
    pub fn any(&self) -> bool {
        *self != Self::default()
    }

    /// A comma-separated list of detail names, or `all`, or `none`.
    pub fn parse(list: &str) -> Result<Self, String> {
        let mut detail = Self::default();
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "all" => detail = Self::all(),
                "none" => detail = Self::default(),
                _ => {
                    let Some((_, flag)) = Self::NAMED.iter().find(|(n, _)| *n == name) else {
                        let names: Vec<&str> = Self::NAMED.iter().map(|(n, _)| *n).collect();
                        return Err(format!(
                            "{name:?} is no scene detail (all, none, {})",
                            names.join(", ")
                        ));
                    };
                    *flag(&mut detail) = true;
                }
            }
        }
        Ok(detail)
    }

    /// The names of the details that are on, comma-separated (`none` for none).
    pub fn names(&self) -> String {
        let mut copy = *self;
        let on: Vec<&str> = Self::NAMED
            .iter()
            .filter(|(_, flag)| *flag(&mut copy))
            .map(|(n, _)| *n)
            .collect();
        crate::data::sensor::switch_list(on.into_iter())
    }
}

impl std::str::FromStr for SceneDetail {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse_and_print_back() {
        assert_eq!(SceneDetail::parse("none").unwrap(), SceneDetail::default());
        assert_eq!(SceneDetail::parse("all").unwrap(), SceneDetail::all());
        let d = SceneDetail::parse("shadows, boundaries").unwrap();
        assert!(d.shadows && !d.textures && d.boundaries);
        assert_eq!(d.names(), "shadows,boundaries");
        assert_eq!(SceneDetail::default().names(), "none");
        assert_eq!(
            SceneDetail::parse(&SceneDetail::all().names()).unwrap(),
            SceneDetail::all()
        );
        let err = SceneDetail::parse("shadow").unwrap_err();
        assert!(
            err.contains("\"shadow\"") && err.contains("textures"),
            "{err}"
        );
    }
}
