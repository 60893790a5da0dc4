//! The values people type on a command line or write in a file. Closed
//! sets of named values (the tasks, priors, paradigms, grasp rules and
//! splits) list their values once ([`Named::VALUES`]); [`parse`] reads a
//! name back, forgiving case, spaces and `_` for `-`, and its error names
//! the value and every choice. Values with a syntax of their own (`I/N`,
//! `x,y,w,h`, `cpu:4`) fail with an [`InvalidValue`] that says what is wrong.

/// A closed set of values with one canonical name each.
pub trait Named: Copy + PartialEq + Sized + 'static {
    /// What one value is, for messages: `task`, `prior`.
    const WHAT: &'static str;
    /// Every value, in the order people see them listed.
    const VALUES: &'static [Self];
    /// The canonical name: what [`parse`] reads back and files store
    /// (lowercase, words joined by `-`).
    fn name(self) -> &'static str;
    /// Other spellings [`parse`] accepts (none unless a set says so).
    fn aliases(self) -> &'static [&'static str] {
        &[]
    }
}

/// Implements [`Named`] for an enum whose inherent `name(self)` gives the
/// canonical names, and `FromStr` through [`parse`]:
/// `vrb_choice::named!(Task, "task", &Task::ALL);` (no aliases; a set with
/// aliases implements [`Named`] itself).
#[macro_export]
macro_rules! named {
    ($t:ty, $what:expr, $values:expr) => {
        impl $crate::Named for $t {
            const WHAT: &'static str = $what;
            const VALUES: &'static [Self] = $values;
            fn name(self) -> &'static str {
                <$t>::name(self)
            }
        }
        $crate::from_str_by_name!($t);
    };
}

/// `FromStr` for a [`Named`] set, through [`parse`].
#[macro_export]
macro_rules! from_str_by_name {
    ($t:ty) => {
        impl ::core::str::FromStr for $t {
            type Err = $crate::UnknownName;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                $crate::parse(s)
            }
        }
    };
}

/// A name that is not one of a set's.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{given}` (one of: {})", .choices.join(", "))]
pub struct UnknownName {
    /// The set's [`Named::WHAT`].
    pub what: &'static str,
    /// The name as given.
    pub given: String,
    /// Every canonical name of the set.
    pub choices: Vec<&'static str>,
}

/// A value that does not read as what it should be.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{what} `{given}`: {why}")]
pub struct InvalidValue {
    /// What it was meant to be, as people see it named (`--shard`).
    pub what: &'static str,
    /// The value as given.
    pub given: String,
    /// What is wrong and what is expected.
    pub why: String,
}

impl InvalidValue {
    /// `given` is no valid `what`, because `why`.
    pub fn new(what: &'static str, given: &str, why: impl Into<String>) -> Self {
        InvalidValue {
            what,
            given: given.to_string(),
            why: why.into(),
        }
    }
}

/// The value of `T` named `s` (its name or an alias; case, surrounding
/// spaces and `_` for `-` do not matter).
pub fn parse<T: Named>(s: &str) -> Result<T, UnknownName> {
    let key = s.trim().to_ascii_lowercase().replace('_', "-");
    T::VALUES
        .iter()
        .copied()
        .find(|v| v.name() == key || v.aliases().contains(&key.as_str()))
        .ok_or_else(|| UnknownName {
            what: T::WHAT,
            given: s.to_string(),
            choices: T::VALUES.iter().map(|v| v.name()).collect(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[derive(Clone, Copy, Debug, PartialEq)]
    enum Fruit {
        Apple,
        BloodOrange,
    }

    impl Named for Fruit {
        const WHAT: &'static str = "fruit";
        const VALUES: &'static [Self] = &[Fruit::Apple, Fruit::BloodOrange];
        fn name(self) -> &'static str {
            match self {
                Fruit::Apple => "apple",
                Fruit::BloodOrange => "blood-orange",
            }
        }
        fn aliases(self) -> &'static [&'static str] {
            match self {
                Fruit::Apple => &["pomme"],
                Fruit::BloodOrange => &[],
            }
        }
    }

    #[test]
    fn names_aliases_and_loose_spellings_parse() {
        for &f in Fruit::VALUES {
            assert_eq!(parse::<Fruit>(f.name()), Ok(f));
        }
        assert_eq!(parse::<Fruit>("pomme"), Ok(Fruit::Apple));
        assert_eq!(parse::<Fruit>(" Blood_Orange "), Ok(Fruit::BloodOrange));
    }

    #[test]
    fn an_unknown_name_is_named_with_every_choice() {
        let e = parse::<Fruit>("pear").unwrap_err();
        assert_eq!(e.given, "pear");
        assert_eq!(
            e.to_string(),
            "unknown fruit `pear` (one of: apple, blood-orange)"
        );
    }

    proptest! {
        #[test]
        fn parse_accepts_exactly_the_names_and_aliases(s in "[a-z_ -]{0,14}") {
            let key = s.trim().replace('_', "-");
            let known = ["apple", "pomme", "blood-orange"].contains(&key.as_str());
            prop_assert_eq!(parse::<Fruit>(&s).is_ok(), known);
        }
    }
}
