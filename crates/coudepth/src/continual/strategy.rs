//! The methods compared in every table (METHOD.md §3.4) and how a step chooses its data.

pub use crate::config::Method;

impl Method {
    /// Table label.
    pub fn label(self) -> &'static str {
        match self {
            Method::Ft => "FT",
            Method::Comoda => "COMODA",
            Method::Reg => "Reg.",
            Method::Rep => "Rep.",
            Method::Prop => "Prop.",
        }
    }
    /// Whether some steps train on replayed samples.
    pub fn replays(self) -> bool {
        matches!(self, Method::Comoda | Method::Rep | Method::Prop)
    }
    /// Whether hard online samples are stored (D_t > 1).
    pub fn stores(self) -> bool {
        matches!(self, Method::Rep | Method::Prop)
    }
    /// Whether the magnitude regulariser is on.
    pub fn regularises(self) -> bool {
        matches!(self, Method::Reg | Method::Prop)
    }
}

/// Where a replayed sample comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// The stored hard samples.
    Stored,
    /// The pre-training set.
    Pretrain,
}

/// The source of one replay draw: stored samples or the pre-training set with probability 0.5
/// each, the pre-training set only until more than 10 samples are stored (and always for
/// methods that store nothing).
pub fn replay_source(method: Method, stored: usize, rng: &mut crate::rng::SeededRng) -> Source {
    if method.stores() && stored > 10 && rng.chance(0.5) { Source::Stored } else { Source::Pretrain }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SeededRng;

    #[test]
    fn table_of_methods() {
        assert!(!Method::Ft.replays() && !Method::Ft.regularises() && !Method::Ft.stores());
        assert!(Method::Comoda.replays() && !Method::Comoda.stores() && !Method::Comoda.regularises());
        assert!(Method::Reg.regularises() && !Method::Reg.replays());
        assert!(Method::Rep.replays() && Method::Rep.stores() && !Method::Rep.regularises());
        assert!(Method::Prop.replays() && Method::Prop.stores() && Method::Prop.regularises());
        assert_eq!(Method::parse("PROP").unwrap(), Method::Prop);
        assert!(Method::parse("ewc").is_err());
    }

    #[test]
    fn pretraining_replay_until_more_than_ten_are_stored() {
        let mut rng = SeededRng::new(0);
        assert!((0..100).all(|_| replay_source(Method::Prop, 10, &mut rng) == Source::Pretrain));
        let n = (0..4000).filter(|_| replay_source(Method::Prop, 11, &mut rng) == Source::Stored).count();
        assert!((1800..2200).contains(&n), "{n}");
        assert!((0..100).all(|_| replay_source(Method::Comoda, 100, &mut rng) == Source::Pretrain));
    }
}
