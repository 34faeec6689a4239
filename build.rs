//! Links binaries and test binaries against libtorch with an rpath, so they run without
//! `LD_LIBRARY_PATH`. torch-sys (links = "tch") exports its library directory as
//! `DEP_TCH_LIBTORCH_LIB`.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    match std::env::var("DEP_TCH_LIBTORCH_LIB") {
        Ok(dir) => {
            // A RUNPATH entry; libtorch's own libraries find their neighbours (libc10, the
            // CUDA runtime stubs) through the RUNPATH they carry themselves.
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        }
        Err(_) => println!(
            "cargo:warning=torch-sys did not report its libtorch directory: binaries will need LD_LIBRARY_PATH"
        ),
    }
}
