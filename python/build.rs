//! The library links HDF5's static archive where libhdf5-dev installs one (../build.rs), but a
//! shared library cannot hold Debian's, which is not position-independent. Named here, the
//! shared libhdf5 comes first on the extension's link line (a crate's own libraries precede
//! its dependencies'): it defines HDF5's symbols before the archive is reached, so the linker
//! (rust-lld) takes none of the archive's objects. One build of the library serves both.
fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rustc-link-lib=dylib=hdf5");
}
