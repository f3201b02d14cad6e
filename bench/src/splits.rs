//! Analysis splits: all pairs, overlap bins and 3D-PSNR bins (METHOD.md §7).

use serde::{Deserialize, Serialize};

use crate::pairs::PairRecord;

/// A way of binning pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum SplitKind {
    /// One bin with every pair.
    All,
    /// Overlap ratio: <= 0.25, (0.25, 0.5], (0.5, 0.75], > 0.75.
    Overlap,
    /// 3D-PSNR: <= 2, (2, 4], (4, 6], > 6 dB.
    #[cfg_attr(feature = "cli", value(name = "3dpsnr"))]
    #[serde(rename = "3dpsnr")]
    Psnr3d,
}

impl SplitKind {
    /// Every split, in report order.
    pub const ALL: [SplitKind; 3] = [SplitKind::All, SplitKind::Overlap, SplitKind::Psnr3d];

    /// The name in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SplitKind::All => "all",
            SplitKind::Overlap => "overlap",
            SplitKind::Psnr3d => "3dpsnr",
        }
    }

    /// The bin edges `(lo, hi]`; the first bin is open below, the last above.
    pub fn edges(self) -> &'static [f64] {
        match self {
            SplitKind::All => &[],
            SplitKind::Overlap => &[0.25, 0.5, 0.75],
            SplitKind::Psnr3d => &[2.0, 4.0, 6.0],
        }
    }

    /// Bin labels, e.g. `<= 0.25`, `(0.25, 0.5]`, `> 0.75`.
    pub fn labels(self) -> Vec<String> {
        let e = self.edges();
        if e.is_empty() {
            return vec!["all".into()];
        }
        let unit = if self == SplitKind::Psnr3d { " dB" } else { "" };
        let mut out = vec![format!("<= {}{unit}", e[0])];
        for w in e.windows(2) {
            out.push(format!("({}, {}]{unit}", w[0], w[1]));
        }
        out.push(format!("> {}{unit}", e[e.len() - 1]));
        out
    }

    /// The bin of a pair, or `None` when the pair has no value for this split (no
    /// 3D-PSNR because nothing overlaps).
    pub fn bin(self, pair: &PairRecord) -> Option<usize> {
        let value = match self {
            SplitKind::All => return Some(0),
            SplitKind::Overlap => pair.overlap,
            SplitKind::Psnr3d => pair.psnr3d_db?,
        };
        Some(self.edges().iter().filter(|&&e| value > e).count())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::Pose;

    fn pair(overlap: f64, psnr: Option<f64>) -> PairRecord {
        PairRecord {
            pair_id: "s:0:1".into(),
            sequence: "s".into(),
            ref_id: "0".into(),
            src_id: "1".into(),
            gt_ref_from_src: Pose::identity(),
            overlap,
            psnr3d_db: psnr,
        }
    }

    #[test]
    fn bins_are_closed_above() {
        let o = SplitKind::Overlap;
        assert_eq!(o.bin(&pair(0.25, None)), Some(0));
        assert_eq!(o.bin(&pair(0.2501, None)), Some(1));
        assert_eq!(o.bin(&pair(0.75, None)), Some(2));
        assert_eq!(o.bin(&pair(0.9, None)), Some(3));
        let p = SplitKind::Psnr3d;
        assert_eq!(p.bin(&pair(0.5, Some(2.0))), Some(0));
        assert_eq!(p.bin(&pair(0.5, Some(6.5))), Some(3));
        assert_eq!(p.bin(&pair(0.5, None)), None);
        assert_eq!(
            o.labels(),
            vec!["<= 0.25", "(0.25, 0.5]", "(0.5, 0.75]", "> 0.75"]
        );
    }
}
