//! Matrix products in bf16 on Intel's matrix units (AMX), with fp32 accumulation: the inputs are
//! rounded to bf16 (nearest even) and packed into tiles, the tile products accumulate in fp32, and
//! the result is added to the destination in fp32. Detected at run time (CPUID, the OS's XCR0 and
//! Linux's `arch_prctl` permission for the tile data); where AMX is missing every product stays on
//! the fp32 gemm.
//!
//! Tiles: `tmm0..tmm3` hold a 32 x 32 block of the result (2 x 2 tiles of 16 x 16 fp32),
//! `tmm4`/`tmm5` two 16-row strips of the left matrix (16 x 32 bf16 each), `tmm6`/`tmm7` two
//! 16-column strips of the right matrix in the VNNI layout (16 pairs of rows x 16 columns x 2).

use std::arch::asm;
use std::sync::OnceLock;

/// Rows, columns and depth are padded to multiples of these.
const BLOCK: usize = 32;

/// Whether this process may use AMX bf16 (checked once: CPU, OS, permission).
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(detect)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> bool {
    use std::arch::x86_64::{__cpuid_count, _xgetbv};
    let leaf7 = __cpuid_count(7, 0);
    let (amx_bf16, amx_tile) = (leaf7.edx & (1 << 22) != 0, leaf7.edx & (1 << 24) != 0);
    let osxsave = __cpuid_count(1, 0).ecx & (1 << 27) != 0;
    if !(amx_bf16 && amx_tile && osxsave) {
        return false;
    }
    #[target_feature(enable = "xsave")]
    unsafe fn xcr0() -> u64 {
        _xgetbv(0)
    }
    // Safety: OSXSAVE is set, so XGETBV may be executed.
    let xcr0 = unsafe { xcr0() };
    // XTILECFG (bit 17) and XTILEDATA (bit 18) enabled by the OS.
    if xcr0 & (3 << 17) != 3 << 17 {
        return false;
    }
    // Linux hands out the tile data state only on request (ARCH_REQ_XCOMP_PERM, XTILEDATA).
    const SYS_ARCH_PRCTL: i64 = 158;
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    let ret: i64;
    // Safety: a plain system call with two integer arguments; it changes only the permission.
    unsafe {
        asm!(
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

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}

#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    colsb: [u16; 16],
    rows: [u8; 16],
}

/// Loads the tile configuration on this thread (8 tiles of 16 rows x 64 bytes).
///
/// # Safety
///
/// [`available`] must have returned true.
unsafe fn configure() {
    let mut config = TileConfig {
        palette: 1,
        start_row: 0,
        reserved: [0; 14],
        colsb: [0; 16],
        rows: [0; 16],
    };
    for t in 0..8 {
        config.colsb[t] = 64;
        config.rows[t] = 16;
    }
    asm!("ldtilecfg [{0}]", in(reg) &config as *const TileConfig, options(nostack, readonly));
}

/// Releases the tiles (so the thread's saved state is small again).
unsafe fn release() {
    asm!("tilerelease", options(nostack, nomem));
}

/// fp32 to bf16, rounding to nearest even (NaN stays NaN).
#[inline(always)]
fn bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    let rounded = (bits.wrapping_add(0x7FFF + ((bits >> 16) & 1)) >> 16) as u16;
    let quiet_nan = ((bits >> 16) | 0x40) as u16;
    // Branch-free, so the packing loops vectorise.
    if x.is_nan() {
        quiet_nan
    } else {
        rounded
    }
}

use std::arch::x86_64::*;

/// 16 fp32 at `p` to 16 bf16 (nearest even; NaN stays NaN), as the same rounding as [`bf16`].
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
unsafe fn bf16x16(p: *const f32) -> __m256i {
    let xf = _mm512_loadu_ps(p);
    let x = _mm512_castps_si512(xf);
    let high = _mm512_srli_epi32::<16>(x);
    let lsb = _mm512_and_si512(high, _mm512_set1_epi32(1));
    let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(
        x,
        _mm512_add_epi32(lsb, _mm512_set1_epi32(0x7FFF)),
    ));
    let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(xf, xf);
    let quiet = _mm512_or_si512(high, _mm512_set1_epi32(0x40));
    _mm512_cvtepi32_epi16(_mm512_mask_mov_epi32(rounded, nan, quiet))
}

/// The left matrix `[m, k]` (strided) as row-major bf16 `[mp, kp]`, zero-padded.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn pack_left(
    (m, k): (usize, usize),
    (lhs, rs, cs): (*const f32, usize, usize),
    (mp, kp): (usize, usize),
    out: &mut Vec<u16>,
) {
    // Only the padding is zeroed; everything else is written below (a reused buffer keeps the
    // last product's values until then).
    if out.len() < mp * kp {
        out.resize(mp * kp, 0);
    }
    if kp > k {
        for row in out.chunks_exact_mut(kp).take(m) {
            row[k..].fill(0);
        }
    }
    out[m * kp..mp * kp].fill(0);
    if cs == 1 {
        for (r, row) in out.chunks_exact_mut(kp).take(m).enumerate() {
            let src = lhs.add(r * rs);
            let mut c = 0;
            while c + 16 <= k {
                _mm256_storeu_si256(row.as_mut_ptr().add(c) as *mut __m256i, bf16x16(src.add(c)));
                c += 16;
            }
            for (c, o) in row.iter_mut().enumerate().take(k).skip(c) {
                *o = bf16(*src.add(c));
            }
        }
    } else if rs == 1 {
        // Transposed (column-major): a depth's rows are contiguous. Blocks of 16 depths x 16
        // rows are converted a depth at a time, transposed on the stack, and written 16 depths
        // per row.
        let mut block = [[0u16; 16]; 16];
        let (m16, k16) = (m / 16 * 16, k / 16 * 16);
        for r in (0..m16).step_by(16) {
            for c in (0..k16).step_by(16) {
                for (i, lane) in block.iter_mut().enumerate() {
                    _mm256_storeu_si256(
                        lane.as_mut_ptr() as *mut __m256i,
                        bf16x16(lhs.add((c + i) * cs + r)),
                    );
                }
                for i in 0..16 {
                    let row = out.as_mut_ptr().add((r + i) * kp + c);
                    for (d, lane) in block.iter().enumerate() {
                        *row.add(d) = lane[i];
                    }
                }
            }
        }
        for r in 0..m {
            let from = if r < m16 { k16 } else { 0 };
            for c in from..k {
                out[r * kp + c] = bf16(*lhs.add(c * cs + r));
            }
        }
    } else {
        for (r, row) in out.chunks_exact_mut(kp).take(m).enumerate() {
            let src = lhs.add(r * rs);
            for (c, o) in row[..k].iter_mut().enumerate() {
                *o = bf16(*src.add(c * cs));
            }
        }
    }
}

/// The right matrix `[k, n]` (strided) in the VNNI layout: for each 16-column strip, `kp / 2` rows
/// of 16 columns x 2 consecutive depths, zero-padded to `[np / 16][kp / 2][16][2]`.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn pack_right(
    (k, n): (usize, usize),
    (rhs, rs, cs): (*const f32, usize, usize),
    (kp, np): (usize, usize),
    out: &mut Vec<u16>,
) {
    let strip = kp * 16;
    if out.len() < np / 16 * strip {
        out.resize(np / 16 * strip, 0);
    }
    // Zero the padding before the values go in: the depths from the last (possibly half-filled)
    // pair on, in every strip, and every strip with columns past `n`.
    for s in 0..np / 16 {
        let strip_out = &mut out[s * strip..(s + 1) * strip];
        if (s + 1) * 16 > n {
            strip_out.fill(0);
        } else {
            strip_out[(k / 2) * 32..].fill(0);
        }
    }
    let full = n / 16 * 16;
    if cs == 1 {
        // Row-major: two rows (depths 2p, 2p + 1) of 16 columns interleave into one tile row.
        for p in 0..k.div_ceil(2) {
            let (d0, d1) = (2 * p, 2 * p + 1);
            for j in (0..full).step_by(16) {
                let lo = _mm512_cvtepu16_epi32(bf16x16(rhs.add(d0 * rs + j)));
                let hi = if d1 < k {
                    _mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(bf16x16(rhs.add(d1 * rs + j))))
                } else {
                    _mm512_setzero_si512()
                };
                let dst = out.as_mut_ptr().add((j / 16) * strip + p * 32);
                _mm512_storeu_si512(dst as *mut __m512i, _mm512_or_si512(lo, hi));
            }
        }
    } else if rs == 1 {
        // Column-major (a transposed weight): a column's depths are contiguous; 32 of them make
        // 16 pairs, which go down the column's place in 16 tile rows.
        let mut lanes = [0u16; 32];
        for j in 0..full {
            let col = rhs.add(j * cs);
            let base = (j / 16) * strip + (j % 16) * 2;
            let mut d = 0;
            while d + 32 <= k {
                _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, bf16x16(col.add(d)));
                _mm256_storeu_si256(
                    lanes.as_mut_ptr().add(16) as *mut __m256i,
                    bf16x16(col.add(d + 16)),
                );
                let pairs = lanes.as_ptr() as *const u32;
                let dst = out.as_mut_ptr().add(base + (d / 2) * 32) as *mut u32;
                for p in 0..16 {
                    // Tile row `p` of this chunk is 16 u32 (32 u16) wide.
                    *dst.add(p * 16) = *pairs.add(p);
                }
                d += 32;
            }
            for d in d..k {
                out[base + (d / 2) * 32 + (d % 2)] = bf16(*col.add(d));
            }
        }
    }
    // Whatever the fast paths left (other strides, the last columns): element by element.
    let first_left = if cs == 1 || rs == 1 { full } else { 0 };
    for d in 0..k {
        let pair = (d / 2) * 32 + (d % 2);
        for j in first_left..n {
            out[(j / 16) * strip + pair + (j % 16) * 2] = bf16(*rhs.add(d * rs + j * cs));
        }
    }
}

/// Stores the 32 x 32 result block (`tmm0..tmm3`) at `dst`, rows `stride` bytes apart.
#[inline(always)]
unsafe fn store_block(dst: *mut f32, stride: usize) {
    asm!(
        "tilestored [{c0} + {s}*1], tmm0",
        "tilestored [{c1} + {s}*1], tmm1",
        "tilestored [{c2} + {s}*1], tmm2",
        "tilestored [{c3} + {s}*1], tmm3",
        c0 = in(reg) dst,
        c1 = in(reg) dst.add(16),
        c2 = in(reg) dst.byte_add(16 * stride),
        c3 = in(reg) dst.byte_add(16 * stride).add(16),
        s = in(reg) stride,
        options(nostack)
    );
}

/// `dst = (accumulate ? dst : 0) + beta * lhs * rhs` on raw strided matrices, in bf16 on AMX.
///
/// # Safety
///
/// [`available`] must have returned true; every element the sizes and strides reach must lie
/// inside live allocations, and `dst` must not overlap the inputs or anything another thread
/// writes meanwhile.
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_bf16(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (*const f32, usize, usize),
    (rhs, rhs_rs, rhs_cs): (*const f32, usize, usize),
    beta: f32,
) {
    if m == 0 || n == 0 {
        return;
    }
    let (mp, np, kp) = (
        m.next_multiple_of(BLOCK),
        n.next_multiple_of(BLOCK),
        k.max(1).next_multiple_of(BLOCK),
    );
    thread_local! {
        // The packed operands, reused from call to call (fresh pages for every product cost
        // page faults and the kernel's zeroing).
        static PACKED: std::cell::RefCell<(Vec<u16>, Vec<u16>)> = const {
            std::cell::RefCell::new((Vec::new(), Vec::new()))
        };
    }
    PACKED.with_borrow_mut(|(a, b)| {
        pack_left((m, k), (lhs, lhs_rs, lhs_cs), (mp, kp), a);
        pack_right((k, n), (rhs, rhs_rs, rhs_cs), (kp, np), b);
        tile_product(
            (m, n),
            (mp, np, kp),
            a,
            b,
            dst,
            (dst_rs, dst_cs),
            accumulate,
            beta,
        );
    });
}

/// The tile loop of [`gemm_bf16`] over packed operands.
#[allow(clippy::too_many_arguments)]
unsafe fn tile_product(
    (m, n): (usize, usize),
    (mp, np, kp): (usize, usize, usize),
    a: &[u16],
    b: &[u16],
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    beta: f32,
) {
    let strip = kp * 16;
    let a_stride = kp * 2;
    let mut block = [0f32; BLOCK * BLOCK];
    configure();
    // Row blocks outside, column blocks inside: the two left strips (2 x 16 x kp bf16) stay in
    // the L1 cache while the packed right matrix streams from L2.
    for i in (0..mp).step_by(BLOCK) {
        let a0 = a.as_ptr().add(i * kp);
        let a1 = a0.add(16 * kp);
        for j in (0..np).step_by(BLOCK) {
            let b0 = b.as_ptr().add((j / 16) * strip);
            let b1 = b0.add(strip);
            asm!(
                "tilezero tmm0",
                "tilezero tmm1",
                "tilezero tmm2",
                "tilezero tmm3",
                options(nostack, nomem)
            );
            for kk in (0..kp).step_by(32) {
                asm!(
                    "tileloadd tmm4, [{a0} + {sa}*1]",
                    "tileloadd tmm5, [{a1} + {sa}*1]",
                    "tileloadd tmm6, [{b0} + {sb}*1]",
                    "tileloadd tmm7, [{b1} + {sb}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    a0 = in(reg) a0.add(kk),
                    a1 = in(reg) a1.add(kk),
                    b0 = in(reg) b0.add(kk * 16),
                    b1 = in(reg) b1.add(kk * 16),
                    sa = in(reg) a_stride,
                    sb = in(reg) 64usize,
                    options(nostack, readonly)
                );
            }
            let rows = (m - i.min(m)).min(BLOCK);
            let cols = (n - j.min(n)).min(BLOCK);
            if rows == BLOCK && cols == BLOCK && dst_cs == 1 && !accumulate && beta == 1.0 {
                // A full block into a row-major destination: the tiles go straight there.
                store_block(dst.add(i * dst_rs + j), dst_rs * 4);
                continue;
            }
            store_block(block.as_mut_ptr(), BLOCK * 4);
            for r in 0..rows {
                let src = &block[r * BLOCK..r * BLOCK + cols];
                let out = dst.add((i + r) * dst_rs + j * dst_cs);
                if dst_cs == 1 {
                    let out = std::slice::from_raw_parts_mut(out, cols);
                    if accumulate {
                        out.iter_mut().zip(src).for_each(|(o, v)| *o += beta * v);
                    } else {
                        out.iter_mut().zip(src).for_each(|(o, v)| *o = beta * v);
                    }
                } else {
                    for (c, v) in src.iter().enumerate() {
                        let o = out.add(c * dst_cs);
                        *o = if accumulate { *o + beta * v } else { beta * v };
                    }
                }
            }
        }
    }
    release();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(
        (m, n, k): (usize, usize, usize),
        a: &[f32],
        (a_rs, a_cs): (usize, usize),
        b: &[f32],
        (b_rs, b_cs): (usize, usize),
        round: bool,
    ) -> Vec<f64> {
        let r = |x: f32| {
            if round {
                f32::from_bits((bf16(x) as u32) << 16) as f64
            } else {
                x as f64
            }
        };
        let mut out = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k)
                    .map(|d| r(a[i * a_rs + d * a_cs]) * r(b[d * b_rs + j * b_cs]))
                    .sum();
            }
        }
        out
    }

    #[test]
    fn bf16_rounds_to_nearest_even() {
        assert_eq!(bf16(1.0), 0x3F80);
        // 1 + 2^-8 is halfway between two bf16 values: ties go to the even one (1.0).
        assert_eq!(bf16(1.0 + 1.0 / 256.0), 0x3F80);
        // 1 + 3 * 2^-8 is halfway too; the even neighbour is above.
        assert_eq!(bf16(1.0 + 3.0 / 256.0), 0x3F82);
        assert_eq!(bf16(-2.0), 0xC000);
        assert!(f32::from_bits((bf16(f32::NAN) as u32) << 16).is_nan());
    }

    #[test]
    fn amx_products_match_the_bf16_rounded_reference_on_every_layout() {
        if !available() {
            eprintln!("no AMX bf16 on this machine: the AMX kernel is not exercised");
            return;
        }
        let mut state = 7u64;
        let mut next = || {
            let x = contract::splitmix64(&mut state);
            ((x >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        };
        // The encoder's shapes (rows x out x in) and odd edges.
        for &(m, n, k) in &[
            (1, 1, 1),
            (17, 33, 31),
            (40, 256, 256),
            (96, 1024, 256),
            (64, 256, 1024),
            (50, 40, 32),
        ] {
            let a: Vec<f32> = (0..m * k).map(|_| next()).collect();
            let b: Vec<f32> = (0..k * n).map(|_| next()).collect();
            for (a_str, b_str) in [
                ((k, 1), (n, 1)),
                ((1, m), (1, k)),
                ((k, 1), (1, k)),
                ((1, m), (n, 1)),
            ] {
                let exact = reference((m, n, k), &a, a_str, &b, b_str, false);
                let rounded = reference((m, n, k), &a, a_str, &b, b_str, true);
                let mut out = vec![0.5f32; m * n];
                for accumulate in [false, true] {
                    out.iter_mut().for_each(|o| *o = 0.5);
                    unsafe {
                        gemm_bf16(
                            (m, n, k),
                            out.as_mut_ptr(),
                            (n, 1),
                            accumulate,
                            (a.as_ptr(), a_str.0, a_str.1),
                            (b.as_ptr(), b_str.0, b_str.1),
                            2.0,
                        )
                    };
                    let base = if accumulate { 0.5 } else { 0.0 };
                    for idx in 0..m * n {
                        let got = out[idx] as f64;
                        // fp32 accumulation of exact bf16 products: only summation rounding.
                        let want = base + 2.0 * rounded[idx];
                        assert!(
                            (got - want).abs() <= 1e-5 * (1.0 + want.abs()) * (k as f64).sqrt(),
                            "{m}x{n}x{k} {a_str:?} {b_str:?} [{idx}]: {got} vs {want}"
                        );
                        // And bf16 rounding of the inputs stays within its expected size.
                        let full = base + 2.0 * exact[idx];
                        assert!(
                            (got - full).abs() <= 2.0 * 2f64.powi(-8) * (k as f64).sqrt() + 1e-6,
                            "{m}x{n}x{k}: {got} vs exact {full}"
                        );
                    }
                }
            }
        }
    }
}
