//! Deterministic sharding by video id: the same video always falls in the
//! same shard of N, on every machine, so array jobs split the work.

use std::str::FromStr;

/// Shard `index` of `count` (0-based: `--shard 3/16` is the fourth of sixteen).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// Which shard, `0..count`.
    pub index: u32,
    /// How many shards.
    pub count: u32,
}

impl Shard {
    /// Everything.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether a video belongs to this shard: FNV-1a 64 of its id, mod count.
    pub fn contains(&self, video_id: &str) -> bool {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in video_id.bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        h % self.count as u64 == self.index as u64
    }

    /// Whether item `i` of a numbered sequence is this shard's (`i mod count`).
    pub fn contains_index(&self, i: u64) -> bool {
        i % self.count as u64 == self.index as u64
    }

    /// The tag's shard back (`shard-03-of-16`), if it is one.
    pub fn from_tag(tag: &str) -> Option<Self> {
        let rest = tag.strip_prefix("shard-")?;
        let (i, n) = rest.split_once("-of-")?;
        let s = Shard {
            index: i.parse().ok()?,
            count: n.parse().ok()?,
        };
        (s.count > 0 && s.index < s.count).then_some(s)
    }

    /// A file-name tag: `shard-03-of-16`.
    pub fn tag(&self) -> String {
        format!("shard-{:02}-of-{:02}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = vrb_choice::InvalidValue;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            vrb_choice::InvalidValue::new("--shard", s, "expected I/N with 0 <= I < N (e.g. 3/16)")
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (u32, u32) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_video_falls_in_exactly_one_shard() {
        for v in ["P01_01", "P01_02", "P22_107", "P37_103"] {
            let n = (0..16)
                .filter(|i| {
                    Shard {
                        index: *i,
                        count: 16,
                    }
                    .contains(v)
                })
                .count();
            assert_eq!(n, 1, "{v}");
        }
        // Stable across runs and machines (a fixed hash, not std's random one).
        assert!(Shard { index: 0, count: 1 }.contains("P01_01"));
        let spread: Vec<u32> = (0..4)
            .map(|i| {
                (1..=40)
                    .filter(|v| Shard { index: i, count: 4 }.contains(&format!("P01_{v:02}")))
                    .count() as u32
            })
            .collect();
        assert!(spread.iter().all(|c| *c >= 4), "{spread:?}");
    }

    #[test]
    fn bad_shards_are_refused_by_value() {
        for s in ["3/3", "1", "a/4", "0/0", "-1/4"] {
            assert!(s.parse::<Shard>().unwrap_err().to_string().contains(s));
        }
        assert_eq!(
            "3/16".parse::<Shard>().unwrap(),
            Shard {
                index: 3,
                count: 16
            }
        );
    }
}
