//! Intel AMX tile kernels for the reduced-precision inference path.
//!
//! No Rust crate exposes AMX (the `x86_amx_intrinsics` are unstable), so the
//! few tile instructions are written with stable `asm!`. The compiler never
//! uses the tile registers itself, so their state survives between the small
//! `asm!` blocks of one kernel call on one thread.
//!
//! Geometry (both precisions): an A tile is 16 rows x 64 bytes of the
//! row-major activations, a B tile 16 rows x 64 bytes of pre-packed weights,
//! a C tile 16 x 16 32-bit accumulators. Each call computes a 32 x 32 block
//! of C with tmm0..tmm3 (2 A tiles in tmm4/tmm5, 2 B tiles in tmm6/tmm7), so
//! every loaded tile feeds two dot-product instructions.
//!
//! Linux hands out the 8 KiB tile state only to processes that ask for it
//! (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`); `p2net_cpu`'s
//! detection asks once per process.

#[cfg(target_arch = "x86_64")]
mod imp {
    use std::arch::asm;

    /// What the CPU (and the kernel) allow.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct Support {
        pub int8: bool,
        pub bf16: bool,
    }

    /// AMX support of this process, from `p2net_cpu`'s one detection
    /// (which asks the kernel for the tile state once). The epilogues use
    /// AVX-512 (F, BW, VL, BF16).
    pub fn support() -> Support {
        let f = p2net_cpu::features();
        let base =
            f.avx512f && f.avx512bw && f.avx512vl && f.avx512bf16 && f.amx_tile && f.amx_permitted;
        Support {
            int8: base && f.amx_int8,
            bf16: base && f.amx_bf16,
        }
    }

    /// The tile configuration: palette 1, eight tiles of 16 rows x 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig([u8; 64]);

    const CONFIG: TileConfig = {
        let mut c = [0u8; 64];
        c[0] = 1;
        let mut t = 0;
        while t < 8 {
            c[16 + 2 * t] = 64; // bytes per row (u16, little endian)
            c[48 + t] = 16; // rows
            t += 1;
        }
        TileConfig(c)
    };

    /// Loads the tile configuration on this thread. Must precede
    /// [`block_32x32`] on every thread (cheap; done once per row block).
    ///
    /// # Safety
    /// [`support`] must have reported AMX.
    pub unsafe fn configure() {
        // SAFETY: CONFIG is a valid 64-byte palette-1 configuration.
        unsafe { asm!("ldtilecfg [{0}]", in(reg) CONFIG.0.as_ptr(), options(nostack)) };
    }

    /// Gives the tile state back (so that context switches of this thread
    /// stay cheap once it stops using AMX).
    ///
    /// # Safety
    /// [`support`] must have reported AMX.
    pub unsafe fn release() {
        // SAFETY: the CPU has AMX (the caller's contract); tilerelease
        // touches no memory.
        unsafe { asm!("tilerelease", options(nostack)) };
    }

    /// One 32 x 32 block of `C = A B` (i32 from u8 x i8 when `INT8`, f32
    /// from bf16 x bf16 otherwise), stored row-major into `c` (32 x 32, 4
    /// bytes each).
    ///
    /// `a` points at row 0, byte 0 of the block's 32 rows of A, `lda` bytes
    /// apart; `b0` and `b1` at the packed weight tiles of the block's two
    /// 16-column groups (consecutive 1 KiB tiles over K); `k_tiles` = K bytes / 64.
    ///
    /// # Safety
    /// [`configure`] ran on this thread; `a` is readable for 32 rows x
    /// `64 * k_tiles` bytes, `b0`/`b1` for `1024 * k_tiles` bytes, `c` is
    /// writable for 4096 bytes.
    #[inline(always)]
    pub unsafe fn block_32x32<const INT8: bool>(
        a: *const u8,
        lda: usize,
        b0: *const u8,
        b1: *const u8,
        k_tiles: usize,
        c: *mut u8,
    ) {
        // SAFETY: the caller's contract (# Safety above) covers both calls.
        unsafe {
            compute_32x32::<INT8>(a, lda, b0, b1, k_tiles);
            store_32x32(c);
        }
    }

    /// The products of [`block_32x32`] into tmm0..tmm3.
    ///
    /// # Safety
    /// [`block_32x32`]'s: [`configure`] ran on this thread; `a`, `b0` and
    /// `b1` are readable for `k_tiles` tiles.
    #[inline(always)]
    unsafe fn compute_32x32<const INT8: bool>(
        a: *const u8,
        lda: usize,
        b0: *const u8,
        b1: *const u8,
        k_tiles: usize,
    ) {
        // SAFETY: block_32x32's contract: tiles configured, a/b0/b1
        // readable for k_tiles tiles.
        unsafe {
            asm!(
                "tilezero tmm0",
                "tilezero tmm1",
                "tilezero tmm2",
                "tilezero tmm3",
                options(nostack)
            );
            let a1 = a.add(16 * lda);
            // Tiles are not renamed: a load into a tile waits until the
            // dot products reading its old contents are done. So each tile
            // is loaded right before its first use, in the order the
            // previous step frees them (A0 after the 2nd product, B0 after
            // the 3rd, ...), instead of all four loads up front, which kept
            // the tile unit waiting on every step (perf: half the samples
            // on the loads).
            // One k step: the same schedule for both precisions, only the
            // dot-product instruction differs.
            macro_rules! k_step {
                ($dp:literal, $off:expr, $boff:expr) => {
                    asm!(
                        "tileloadd tmm4, [{a0} + {lda}*1]",
                        "tileloadd tmm6, [{b0} + {s64}*1]",
                        concat!($dp, " tmm0, tmm4, tmm6"),
                        "tileloadd tmm7, [{b1} + {s64}*1]",
                        concat!($dp, " tmm1, tmm4, tmm7"),
                        "tileloadd tmm5, [{a1} + {lda}*1]",
                        concat!($dp, " tmm2, tmm5, tmm6"),
                        concat!($dp, " tmm3, tmm5, tmm7"),
                        a0 = in(reg) a.add($off),
                        a1 = in(reg) a1.add($off),
                        b0 = in(reg) b0.add($boff),
                        b1 = in(reg) b1.add($boff),
                        lda = in(reg) lda,
                        s64 = in(reg) 64usize,
                        options(nostack, readonly)
                    )
                };
            }
            for kt in 0..k_tiles {
                if INT8 {
                    k_step!("tdpbusd", kt * 64, kt * 1024);
                } else {
                    k_step!("tdpbf16ps", kt * 64, kt * 1024);
                }
            }
        }
    }

    /// tmm0..tmm3 into `c`, row-major 32 x 32, 4 bytes each.
    ///
    /// # Safety
    /// [`block_32x32`]'s: the tiles are configured and `c` is writable for
    /// 32 x 32 x 4 bytes.
    #[inline(always)]
    unsafe fn store_32x32(c: *mut u8) {
        // SAFETY: block_32x32's contract: c writable for 32 x 32 x 4 bytes.
        unsafe {
            asm!(
                "tilestored [{c} + {s}*1], tmm0",
                "tilestored [{c1} + {s}*1], tmm1",
                "tilestored [{c2} + {s}*1], tmm2",
                "tilestored [{c3} + {s}*1], tmm3",
                c = in(reg) c,
                c1 = in(reg) c.add(64),
                c2 = in(reg) c.add(16 * 128),
                c3 = in(reg) c.add(16 * 128 + 64),
                s = in(reg) 128usize,
                options(nostack)
            );
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod imp {
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct Support {
        pub int8: bool,
        pub bf16: bool,
    }
    pub fn support() -> Support {
        Support {
            int8: false,
            bf16: false,
        }
    }
}

pub use imp::*;
