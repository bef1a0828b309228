//! One part of a batch job split over many processes or machines (`--shard K/N`, or the `RANK`
//! and `WORLD_SIZE` a launcher sets): part K of N takes the items whose position in the full
//! list is K modulo N, so the N parts cover the list exactly once and each part keeps its
//! items' global positions (the names of their output files), which makes every part
//! resumable on its own.

use std::fmt;
use std::str::FromStr;

use crate::KittiError;

/// Part `index` (0-based) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This part, 0-based.
    pub index: usize,
    /// Parts in all.
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Self::ALL
    }
}

impl Shard {
    /// The whole job in one part.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Part `index` of `count`; fails unless `index < count`.
    pub fn new(index: usize, count: usize) -> Result<Self, KittiError> {
        if count == 0 || index >= count {
            return Err(KittiError::invalid_text(
                "shard",
                format!("shard {index}/{count}: the part K of K/N counts from 0 and must be below N ≥ 1"),
            ));
        }
        Ok(Self { index, count })
    }

    /// The part a launcher assigned through `RANK` and `WORLD_SIZE` (as torchrun or a job
    /// array script sets them), or [`Shard::ALL`] when `WORLD_SIZE` is unset.
    pub fn from_env() -> Result<Self, KittiError> {
        Self::from_lookup(|k| std::env::var(k).ok())
    }

    /// As [`Shard::from_env`], reading variables through `lookup`.
    pub fn from_lookup(lookup: impl Fn(&str) -> Option<String>) -> Result<Self, KittiError> {
        let Some(world) = lookup("WORLD_SIZE") else {
            return Ok(Self::ALL);
        };
        let number = |key: &str, text: &str| {
            text.trim().parse::<usize>().map_err(|_| {
                KittiError::invalid_text(
                    "shard",
                    format!("environment variable {key}='{text}' is not a non-negative integer"),
                )
            })
        };
        let count = number("WORLD_SIZE", &world)?;
        let index = match lookup("RANK") {
            Some(r) => number("RANK", &r)?,
            None if count == 1 => 0,
            None => {
                return Err(KittiError::invalid_text(
                    "shard",
                    format!("WORLD_SIZE={count} is set but RANK is not"),
                ))
            }
        };
        Self::new(index, count)
    }

    /// Whether the item at `position` of the full list is this part's.
    pub fn contains(&self, position: usize) -> bool {
        position % self.count == self.index
    }

    /// This part's items of `items`, each with its position in the full list.
    pub fn select<T>(&self, items: impl IntoIterator<Item = T>) -> Vec<(usize, T)> {
        items
            .into_iter()
            .enumerate()
            .filter(|(i, _)| self.contains(*i))
            .collect()
    }

    /// True for a real part of a split job (N > 1).
    pub fn is_partial(&self) -> bool {
        self.count > 1
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = KittiError;

    /// `"K/N"`, K counted from 0.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            KittiError::invalid_text(
                "shard",
                format!("'{s}' is not a shard K/N (part K, from 0, of N parts; e.g. 0/4)"),
            )
        };
        let (k, n) = s.trim().split_once('/').ok_or_else(bad)?;
        let k = k.trim().parse::<usize>().map_err(|_| bad())?;
        let n = n.trim().parse::<usize>().map_err(|_| bad())?;
        Self::new(k, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_cover_the_list_exactly_once() {
        let items: Vec<u32> = (0..23).collect();
        let mut seen = Vec::new();
        for k in 0..4 {
            let part = Shard::new(k, 4).unwrap().select(items.iter().copied());
            assert!(part.iter().all(|(i, v)| *i as u32 == *v && i % 4 == k));
            seen.extend(part.into_iter().map(|(i, _)| i));
        }
        seen.sort_unstable();
        assert_eq!(seen, (0..23).collect::<Vec<_>>());
        assert_eq!(Shard::ALL.select(items.iter()).len(), 23);
    }

    #[test]
    fn text_and_environment_are_checked() {
        assert_eq!(
            "2/5".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 5 }
        );
        for bad in ["5/5", "1/0", "x/2", "3", "-1/2"] {
            let e = bad.parse::<Shard>().unwrap_err().to_string();
            assert!(e.contains("shard"), "{bad}: {e}");
        }
        let env = |pairs: &[(&str, &str)]| {
            let map: std::collections::HashMap<String, String> = pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect();
            Shard::from_lookup(|k| map.get(k).cloned())
        };
        assert_eq!(env(&[]).unwrap(), Shard::ALL);
        assert_eq!(
            env(&[("WORLD_SIZE", "3"), ("RANK", "2")]).unwrap(),
            Shard { index: 2, count: 3 }
        );
        assert!(env(&[("WORLD_SIZE", "3")]).is_err());
        assert!(env(&[("WORLD_SIZE", "3"), ("RANK", "3")]).is_err());
    }
}
