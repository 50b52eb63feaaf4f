//! Links the `vtolflock` binary with `-z keep-text-section-prefix`, so that the functions of
//! an agent's turn, which carry `#[unsafe(link_section = ".text.hot.vtolflock")]`, sit
//! together in one `.text.hot` output section, and the code the compiler knows is cold in
//! `.text.unlikely`, instead of both spread through the 14 MiB of `.text` in input order.
//!
//! Why: after every context switch the turn's pages are walked into the TLB again (50 or
//! more processes per CPU outnumber its address-space tags), and at N = 100 a turn touched
//! 26 pages of code; grouped, 18 (docs/performance-log.md, "The turn's code in one
//! place"). Both lld (rustc's default linker here) and GNU ld accept the option.

fn main() {
    println!("cargo:rustc-link-arg-bins=-Wl,-z,keep-text-section-prefix");
    println!("cargo:rerun-if-changed=build.rs");
}
