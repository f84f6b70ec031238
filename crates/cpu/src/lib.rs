//! The CPU's SIMD tier, detected once per process: the one dispatch table
//! of every hand-written kernel in p2net (the int8/bf16 layers and the
//! softmax in `p2net-kitti`, the kd-tree leaf scan in `p2net-temporal`).
//!
//! The x86 tiers are ordered, each implying the ones below it; `neon`
//! (aarch64) implies `scalar` only:
//!
//! | tier | needs | used for |
//! |---|---|---|
//! | `scalar` | nothing | the reference kernels (plain Rust, any CPU) |
//! | `neon` | aarch64 (Advanced SIMD is part of it) | int8 layers through rten-gemm's kernels (NEON / dot product / i8mm, its own dispatch); the rest scalar |
//! | `avx2` | AVX2, FMA | int8 `vpmaddubsw`/`vpmaddwd`-class kernels, fp32 FMA, leaf scan, softmax |
//! | `avx512` | AVX-512 F, BW, VL | 16-lane leaf scan and softmax; int8 with `vpdpbusd` where AVX-512 VNNI is there |
//! | `amx` | AMX tile, int8, bf16; AVX-512 BF16; the kernel's leave to use tiles | AMX tiles (`tdpbusd`, `tdpbf16ps`) |
//!
//! The environment variable `P2NET_CPU=scalar|neon|avx2|avx512|amx` picks a
//! lower tier than the CPU's (to test or compare); naming a tier the CPU
//! lacks, or a word that is no tier, is an error ([`selected`]) that the
//! programs report before doing any work. `P2NET_NO_AMX` (any value, the
//! older switch) caps the tier below `amx` when `P2NET_CPU` is not set.
//!
//! This crate has no dependencies, so that every other crate can use it.

// unsafe: CPU feature detection (cpuid, xgetbv) and the AMX permission syscall; every block has its SAFETY comment.
#![allow(unsafe_code)]

use std::fmt;
use std::sync::OnceLock;

/// A SIMD tier; `Scalar < Avx2 < Avx512 < Amx` on x86, `Scalar < Neon` on
/// aarch64 (`Neon` sorts below `Avx2`, so that `tier >= Avx2` means an x86
/// tier; which tiers a CPU runs is [`CpuTier::supported`], not the order).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum CpuTier {
    Scalar,
    Neon,
    Avx2,
    Avx512,
    Amx,
}

impl CpuTier {
    /// Every tier, lowest first.
    pub const ALL: [CpuTier; 5] = [
        CpuTier::Scalar,
        CpuTier::Neon,
        CpuTier::Avx2,
        CpuTier::Avx512,
        CpuTier::Amx,
    ];

    /// The name `P2NET_CPU` takes.
    pub fn name(self) -> &'static str {
        match self {
            CpuTier::Scalar => "scalar",
            CpuTier::Neon => "neon",
            CpuTier::Avx2 => "avx2",
            CpuTier::Avx512 => "avx512",
            CpuTier::Amx => "amx",
        }
    }

    /// What the tier needs, in words.
    pub fn needs(self) -> &'static str {
        match self {
            CpuTier::Scalar => "nothing",
            CpuTier::Neon => "an aarch64 CPU (NEON)",
            CpuTier::Avx2 => "AVX2 and FMA",
            CpuTier::Avx512 => "AVX-512 F, BW and VL",
            CpuTier::Amx => {
                "AMX tile, int8 and bf16, AVX-512 BF16, and the OS's leave to use tiles"
            }
        }
    }

    /// Parses a `P2NET_CPU` value (case and surrounding blanks ignored).
    pub fn parse(s: &str) -> Result<CpuTier, CpuError> {
        let t = s.trim().to_ascii_lowercase();
        CpuTier::ALL
            .into_iter()
            .find(|tier| tier.name() == t)
            .ok_or_else(|| CpuError::Unknown(s.to_string()))
    }

    /// Whether this CPU (and OS) can run the tier.
    pub fn supported(self) -> bool {
        self.runs_on(native())
    }

    /// Whether a CPU of native tier `native` runs this tier: `scalar`
    /// anywhere, `neon` on aarch64 only, an x86 tier on x86 CPUs of that
    /// tier or above.
    pub fn runs_on(self, native: CpuTier) -> bool {
        match self {
            CpuTier::Scalar => true,
            CpuTier::Neon => native == CpuTier::Neon,
            x86 => native != CpuTier::Neon && x86 <= native,
        }
    }

    /// The tiers this CPU runs, lowest first.
    pub fn available() -> Vec<CpuTier> {
        CpuTier::ALL.into_iter().filter(|t| t.supported()).collect()
    }
}

impl fmt::Display for CpuTier {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A refused `P2NET_CPU`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CpuError {
    /// Not one of the tier names.
    Unknown(String),
    /// A tier this CPU (or OS) cannot run.
    Unsupported { asked: CpuTier, native: CpuTier },
}

impl fmt::Display for CpuError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CpuError::Unknown(s) => write!(
                f,
                "P2NET_CPU={s:?} is no CPU tier: use one of scalar, neon, avx2, avx512, amx"
            ),
            CpuError::Unsupported { asked, native } => {
                let lower: Vec<&str> = CpuTier::ALL
                    .iter()
                    .filter(|t| t.runs_on(*native))
                    .map(|t| t.name())
                    .collect();
                write!(
                    f,
                    "P2NET_CPU={asked}: this CPU has no {asked} tier (it needs {}; this CPU \
                     has: {}); use one of {} (or unset P2NET_CPU)",
                    asked.needs(),
                    features().names().join(" "),
                    lower.join(", ")
                )
            }
        }
    }
}

impl std::error::Error for CpuError {}

/// The CPU features the kernels look at.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Features {
    pub avx2: bool,
    pub fma: bool,
    pub avx512f: bool,
    pub avx512bw: bool,
    pub avx512vl: bool,
    pub avx512vnni: bool,
    pub avx512bf16: bool,
    pub avxvnni: bool,
    pub amx_tile: bool,
    pub amx_int8: bool,
    pub amx_bf16: bool,
    /// Linux granted this process the AMX tile state.
    pub amx_permitted: bool,
    /// aarch64 (Advanced SIMD is mandatory there).
    pub neon: bool,
}

impl Features {
    /// The names of the features present, as `/proc/cpuinfo` spells them.
    pub fn names(&self) -> Vec<&'static str> {
        let all = [
            (self.avx2, "avx2"),
            (self.fma, "fma"),
            (self.avx512f, "avx512f"),
            (self.avx512bw, "avx512bw"),
            (self.avx512vl, "avx512vl"),
            (self.avx512vnni, "avx512_vnni"),
            (self.avx512bf16, "avx512_bf16"),
            (self.avxvnni, "avx_vnni"),
            (self.amx_tile, "amx_tile"),
            (self.amx_int8, "amx_int8"),
            (self.amx_bf16, "amx_bf16"),
            (self.neon, "neon"),
        ];
        let mut v: Vec<&'static str> = all.iter().filter(|(on, _)| *on).map(|(_, n)| *n).collect();
        if v.is_empty() {
            v.push("(no SIMD feature the kernels use)");
        }
        v
    }

    /// The highest tier these features allow.
    pub fn tier(&self) -> CpuTier {
        let avx2 = self.avx2 && self.fma;
        let avx512 = avx2 && self.avx512f && self.avx512bw && self.avx512vl;
        let amx = avx512
            && self.avx512bf16
            && self.amx_tile
            && self.amx_int8
            && self.amx_bf16
            && self.amx_permitted;
        if amx {
            CpuTier::Amx
        } else if avx512 {
            CpuTier::Avx512
        } else if avx2 {
            CpuTier::Avx2
        } else if self.neon {
            CpuTier::Neon
        } else {
            CpuTier::Scalar
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn detect() -> Features {
    let mut f = Features {
        avx2: is_x86_feature_detected!("avx2"),
        fma: is_x86_feature_detected!("fma"),
        avx512f: is_x86_feature_detected!("avx512f"),
        avx512bw: is_x86_feature_detected!("avx512bw"),
        avx512vl: is_x86_feature_detected!("avx512vl"),
        avx512vnni: is_x86_feature_detected!("avx512vnni"),
        avx512bf16: is_x86_feature_detected!("avx512bf16"),
        avxvnni: is_x86_feature_detected!("avxvnni"),
        ..Features::default()
    };
    // cpuid leaf 7 exists on every CPU with AVX2; AMX is in its edx.
    // SAFETY: cpuid is available on every x86_64 CPU.
    let max_leaf = std::arch::x86_64::__cpuid(0).eax;
    if max_leaf >= 7 {
        let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
        f.amx_bf16 = leaf7.edx & (1 << 22) != 0;
        f.amx_tile = leaf7.edx & (1 << 24) != 0;
        f.amx_int8 = leaf7.edx & (1 << 25) != 0;
    }
    if f.amx_tile {
        f.amx_permitted = request_tile_state();
    }
    f
}

/// Every aarch64 CPU has Advanced SIMD (NEON); rten-gemm detects its dot
/// product and i8mm extensions itself.
#[cfg(target_arch = "aarch64")]
fn detect() -> Features {
    Features {
        neon: true,
        ..Features::default()
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn detect() -> Features {
    Features::default()
}

/// Asks Linux for the AMX tile state (`arch_prctl(ARCH_REQ_XCOMP_PERM,
/// XFEATURE_XTILEDATA)`): processes get it only on request.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_tile_state() -> bool {
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    const SYS_ARCH_PRCTL: i64 = 158;
    let ret: i64;
    // SAFETY: a plain arch_prctl system call with two integer arguments;
    // rcx and r11 are clobbered by `syscall`.
    unsafe {
        std::arch::asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        );
    }
    ret == 0
}

#[cfg(all(target_arch = "x86_64", not(target_os = "linux")))]
fn request_tile_state() -> bool {
    false
}

/// This CPU's features (detected once; on Linux this also asks for the AMX
/// tile state where the CPU has AMX).
pub fn features() -> &'static Features {
    static FEATURES: OnceLock<Features> = OnceLock::new();
    FEATURES.get_or_init(detect)
}

/// The highest tier this CPU (and OS) runs, whatever `P2NET_CPU` says.
pub fn native() -> CpuTier {
    features().tier()
}

/// The tier `P2NET_CPU` asks for (the value given), checked against
/// this CPU: `None` for unset (or empty) or `native`, which mean the
/// native tier.
pub fn resolve(value: Option<&str>, no_amx: bool) -> Result<CpuTier, CpuError> {
    resolve_on(value, no_amx, native())
}

/// [`resolve`] on a CPU whose native tier is `native` (for tests).
pub fn resolve_on(value: Option<&str>, no_amx: bool, native: CpuTier) -> Result<CpuTier, CpuError> {
    match value.map(str::trim).filter(|v| !v.is_empty()) {
        None => Ok(if no_amx {
            native.min(CpuTier::Avx512)
        } else {
            native
        }),
        Some(v) if v.eq_ignore_ascii_case("native") => Ok(native),
        Some(v) => {
            let asked = CpuTier::parse(v)?;
            if asked.runs_on(native) {
                Ok(asked)
            } else {
                Err(CpuError::Unsupported { asked, native })
            }
        }
    }
}

/// The tier this process runs: the native one, or the one `P2NET_CPU`
/// names, read once. An error where `P2NET_CPU` names an unknown tier or one
/// this CPU lacks; every program should report it before it starts work.
pub fn selected() -> Result<CpuTier, CpuError> {
    static SELECTED: OnceLock<Result<CpuTier, CpuError>> = OnceLock::new();
    SELECTED
        .get_or_init(|| {
            let value = std::env::var("P2NET_CPU").ok();
            let no_amx = std::env::var_os("P2NET_NO_AMX").is_some();
            resolve(value.as_deref(), no_amx)
        })
        .clone()
}

/// [`selected`] for code that cannot return its error (the kd-tree): the
/// native tier where `P2NET_CPU` is refused (never above what the CPU
/// runs). The programs report the refusal themselves, before any such call.
pub fn selected_or_native() -> CpuTier {
    selected().unwrap_or_else(|_| native())
}

/// One line for `p2net info --cpu` and `p2net bench`: the tier in use, the
/// native tier and the features.
pub fn describe() -> String {
    let tier = match selected() {
        Ok(t) if t == native() => format!("{t}"),
        Ok(t) => format!("{t} (P2NET_CPU; native {})", native()),
        Err(e) => format!("{} (P2NET_CPU refused: {e})", native()),
    };
    format!(
        "cpu tier {tier}; features: {}",
        features().names().join(" ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiers_are_ordered_and_parse_by_name() {
        assert!(CpuTier::Scalar < CpuTier::Neon && CpuTier::Neon < CpuTier::Avx2);
        assert!(CpuTier::Avx2 < CpuTier::Avx512);
        assert!(CpuTier::Avx512 < CpuTier::Amx);
        for t in CpuTier::ALL {
            assert_eq!(CpuTier::parse(t.name()), Ok(t));
        }
        assert_eq!(CpuTier::parse(" AVX2 "), Ok(CpuTier::Avx2));
        assert!(matches!(CpuTier::parse("sse"), Err(CpuError::Unknown(_))));
    }

    #[test]
    fn the_override_picks_a_lower_tier_and_refuses_a_higher_one() {
        use CpuTier::*;
        assert_eq!(resolve_on(None, false, Avx2), Ok(Avx2));
        assert_eq!(resolve_on(Some(""), false, Avx2), Ok(Avx2));
        assert_eq!(resolve_on(Some("native"), true, Amx), Ok(Amx));
        assert_eq!(resolve_on(Some("scalar"), false, Avx2), Ok(Scalar));
        assert_eq!(resolve_on(Some("avx2"), false, Amx), Ok(Avx2));
        assert_eq!(resolve_on(None, true, Amx), Ok(Avx512));
        assert_eq!(resolve_on(None, true, Avx2), Ok(Avx2));
        let err = resolve_on(Some("avx512"), false, Avx2).unwrap_err();
        assert_eq!(
            err,
            CpuError::Unsupported {
                asked: Avx512,
                native: Avx2
            }
        );
        let msg = err.to_string();
        assert!(
            msg.contains("P2NET_CPU=avx512") && msg.contains("scalar, avx2"),
            "{msg}"
        );
        let msg = resolve_on(Some("avx3"), false, Amx)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("no CPU tier"), "{msg}");
        // neon only on aarch64, x86 tiers only on x86.
        assert_eq!(resolve_on(Some("scalar"), false, Neon), Ok(Scalar));
        assert_eq!(resolve_on(Some("neon"), false, Neon), Ok(Neon));
        for x86 in [Avx2, Avx512, Amx] {
            assert!(resolve_on(Some(x86.name()), false, Neon).is_err(), "{x86}");
            assert!(resolve_on(Some("neon"), false, x86).is_err(), "{x86}");
        }
        assert!(!Neon.runs_on(Scalar) && !Avx2.runs_on(Scalar));
        let msg = resolve_on(Some("neon"), false, Amx)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("scalar, avx2, avx512, amx"), "{msg}");
        // This CPU: every tier up to the native one, and none above.
        let native = native();
        for t in CpuTier::ALL {
            let runs = t == Scalar || t == native || (native > Neon && t > Neon && t <= native);
            assert_eq!(resolve(Some(t.name()), false).is_ok(), runs, "{t}");
            assert_eq!(t.supported(), runs);
        }
        eprintln!("{}", describe());
    }

    #[test]
    fn features_imply_tiers() {
        let mut f = Features::default();
        assert_eq!(f.tier(), CpuTier::Scalar);
        f.avx2 = true;
        assert_eq!(f.tier(), CpuTier::Scalar, "AVX2 without FMA");
        f.fma = true;
        assert_eq!(f.tier(), CpuTier::Avx2);
        f.avx512f = true;
        f.avx512bw = true;
        assert_eq!(f.tier(), CpuTier::Avx2, "no AVX-512 VL");
        f.avx512vl = true;
        assert_eq!(f.tier(), CpuTier::Avx512);
        f.amx_tile = true;
        f.amx_int8 = true;
        f.amx_bf16 = true;
        f.avx512bf16 = true;
        assert_eq!(f.tier(), CpuTier::Avx512, "tiles not granted");
        f.amx_permitted = true;
        assert_eq!(f.tier(), CpuTier::Amx);
        let arm = Features {
            neon: true,
            ..Features::default()
        };
        assert_eq!(arm.tier(), CpuTier::Neon);
    }
}
