//! Which bf16 hardware the CPU backend uses: detected once per process (CPUID, the kernel's
//! grant of the AMX tile state), overridable by `TINYNAV_CPU_TIER`.

/// Which bf16 hardware the CPU backend uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CpuTier {
    /// Intel AMX tiles (AMX-BF16).
    AmxBf16,
    /// AVX-512 BF16 dot products in zmm registers.
    Avx512Bf16,
    /// No bf16 matrix unit usable: f32 GEMM.
    F32,
}

impl CpuTier {
    /// Name for reports ("amx-bf16", "avx512-bf16", "f32").
    pub fn name(self) -> &'static str {
        match self {
            CpuTier::AmxBf16 => "amx-bf16",
            CpuTier::Avx512Bf16 => "avx512-bf16",
            CpuTier::F32 => "f32",
        }
    }

    /// Whether the bf16 products ([`super::linear_bf16_rows`], [`super::attention_bf16`]) run on this tier.
    pub fn has_bf16(self) -> bool {
        self != CpuTier::F32
    }
}

/// The tier this process uses, decided once: AMX-BF16 where CPUID, XCR0 and the Linux permission
/// grant it, else f32 — or what `TINYNAV_CPU_TIER` asks for, where the CPU has it.
pub fn tier() -> CpuTier {
    static T: std::sync::OnceLock<CpuTier> = std::sync::OnceLock::new();
    *T.get_or_init(|| {
        let detected = detect();
        match std::env::var("TINYNAV_CPU_TIER").as_deref() {
            Ok("f32") => CpuTier::F32,
            Ok("avx512-bf16") if avx512_bf16() => CpuTier::Avx512Bf16,
            _ => detected,
        }
    })
}

/// AVX-512 F, BW and BF16, with the OS saving the zmm state (what the standard detection checks).
pub(super) fn avx512_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
pub(super) fn detect() -> CpuTier {
    use std::arch::x86_64::__cpuid_count;
    let (max, l7) = (__cpuid_count(0, 0).eax, __cpuid_count(7, 0));
    let amx = max >= 7 && (l7.edx >> 24) & 1 == 1 && (l7.edx >> 22) & 1 == 1;
    // OSXSAVE (CPUID.1:ECX bit 27) before XGETBV.
    let osxsave = (__cpuid_count(1, 0).ecx >> 27) & 1 == 1;
    if !(amx && osxsave) {
        return CpuTier::F32;
    }
    let xcr0: u64;
    // SAFETY: XGETBV with ECX = 0 is valid when OSXSAVE is set (checked above).
    unsafe {
        let (lo, hi): (u32, u32);
        std::arch::asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") hi,
                        options(nomem, nostack, preserves_flags));
        xcr0 = (hi as u64) << 32 | lo as u64;
    }
    // XTILECFG (bit 17) and XTILEDATA (bit 18) enabled by the OS.
    if (xcr0 >> 17) & 3 != 3 {
        return CpuTier::F32;
    }
    // arch_prctl(ARCH_REQ_XCOMP_PERM = 0x1023, XFEATURE_XTILEDATA = 18): once per process.
    let ret: i64;
    // SAFETY: a plain syscall with integer arguments; it only changes this process's permitted
    // xsave features.
    unsafe {
        std::arch::asm!("syscall", inlateout("rax") 158i64 => ret, in("rdi") 0x1023i64,
                        in("rsi") 18i64, lateout("rcx") _, lateout("r11") _, options(nostack));
    }
    if ret == 0 {
        CpuTier::AmxBf16
    } else {
        CpuTier::F32
    }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
pub(super) fn detect() -> CpuTier {
    CpuTier::F32
}
