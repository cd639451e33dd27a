//! Runtime CPU dispatch. Kernels are written once as plain fixed-width array code (which LLVM
//! vectorises for SSE2/NEON in the portable build) and compiled a second time with AVX2 enabled,
//! chosen at run time with `is_x86_feature_detected!`. ARM builds use the portable path.

/// Defines `pub(crate) fn $name(args) -> ret` that runs `$generic` compiled for AVX2 when the CPU
/// has it, and the portable compilation otherwise. `$generic` must be `#[inline(always)]`.
macro_rules! dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? => $generic:path) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("popcnt")
                {
                    #[target_feature(enable = "avx2,popcnt,bmi1,bmi2,lzcnt,fma")]
                    fn with_avx2($($arg: $ty),*) $(-> $ret)? {
                        $generic($($arg),*)
                    }
                    // SAFETY: the features enabled for `with_avx2` were detected just above.
                    return unsafe { with_avx2($($arg),*) };
                }
            }
            $generic($($arg),*)
        }
    };
}
pub(crate) use dispatch;
