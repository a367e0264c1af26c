// The host links libsumocpp; embed its folder as rpath so `host` runs without LD_LIBRARY_PATH
// (link args printed by the libsumo crate itself do not reach dependents).
fn main() {
    if let Ok(dir) = std::env::var("DEP_SUMOCPP_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
