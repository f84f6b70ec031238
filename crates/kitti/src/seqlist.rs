use crate::{KittiError, Result};

/// The most sequences one range (`a-b`) may name.
const MAX_RANGE: u32 = 1000;

/// SemanticKITTI names sequences with two digits ("04"); longer numbers are
/// kept as they are.
pub fn format_sequence_id(n: u32) -> String {
    format!("{n:02}")
}

/// Parses `04,05` or `00-03,06,07` into sequence ids in the order given,
/// without repeats.
pub fn parse_sequence_list(spec: &str) -> Result<Vec<String>> {
    let err = |msg: String| KittiError::SequenceList {
        spec: spec.to_string(),
        msg,
    };
    let parse = |s: &str| -> Result<u32> {
        let s = s.trim();
        if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(err(format!("{s:?} is not a sequence number")));
        }
        s.parse::<u32>()
            .map_err(|_| err(format!("{s:?} is not a sequence number")))
    };
    let mut out: Vec<String> = Vec::new();
    for part in spec.split(',') {
        let ids = match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (parse(a)?, parse(b)?);
                if a > b {
                    return Err(err(format!("range {part:?} runs backwards")));
                }
                // A typo like `0-4000000000` must not build a list of
                // billions of ids.
                if b - a >= MAX_RANGE {
                    return Err(err(format!(
                        "range {part:?} spans more than {MAX_RANGE} sequences"
                    )));
                }
                (a..=b).collect::<Vec<_>>()
            }
            None => vec![parse(part)?],
        };
        for id in ids {
            let id = format_sequence_id(id);
            if !out.contains(&id) {
                out.push(id);
            }
        }
    }
    if out.is_empty() {
        return Err(err("no sequences".into()));
    }
    Ok(out)
}

/// One of N shards of a sequence list, for job arrays (`--shard I/N`,
/// 0 <= I < N): shard I takes the sequences at positions I, I + N, I + 2N,
/// ... of the list, so N shards together take every sequence exactly once.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// The sequences of `ids` this shard takes, in list order.
    pub fn select(&self, ids: &[String]) -> Vec<String> {
        ids.iter()
            .skip(self.index)
            .step_by(self.count)
            .cloned()
            .collect()
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    /// `I/N` with 0 <= I < N.
    fn from_str(s: &str) -> std::result::Result<Shard, String> {
        let bad = || format!("{s:?} is not a shard I/N (0 <= I < N, e.g. 0/4)");
        let (i, n) = s.trim().split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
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
    fn shards_partition_the_list() {
        let ids = parse_sequence_list("00-10").unwrap();
        for n in 1..=13 {
            let mut all: Vec<String> = (0..n)
                .flat_map(|i| Shard { index: i, count: n }.select(&ids))
                .collect();
            all.sort();
            assert_eq!(all, ids, "{n} shards");
        }
        let s: Shard = "1/3".parse().unwrap();
        assert_eq!(s.select(&ids), ["01", "04", "07", "10"]);
        assert_eq!("2/20".parse::<Shard>().unwrap().select(&ids), ["02"]);
        assert!("12/20".parse::<Shard>().unwrap().select(&ids).is_empty());
        for bad in ["", "1", "3/3", "0/0", "-1/2", "a/2", "1/b", "1/2/3"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn ranges_and_lists() {
        assert_eq!(
            parse_sequence_list("00-03,06,07,09,10").unwrap(),
            ["00", "01", "02", "03", "06", "07", "09", "10"]
        );
        assert_eq!(parse_sequence_list("4,5,4").unwrap(), ["04", "05"]);
        assert_eq!(parse_sequence_list(" 8 ").unwrap(), ["08"]);
        assert_eq!(parse_sequence_list("123").unwrap(), ["123"]);
    }

    #[test]
    fn bad_lists_are_errors() {
        for bad in ["", "a", "3-1", "1,,2", "-1", "1-", "0x1", "0-4000000000"] {
            assert!(parse_sequence_list(bad).is_err(), "{bad:?} accepted");
        }
    }
}
