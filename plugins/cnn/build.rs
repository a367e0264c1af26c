// The plugin library links libtorch; embed its folder as rpath (torch-sys exports it through its
// `links = "tch"` metadata only to crates that depend on it directly).
fn main() {
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
