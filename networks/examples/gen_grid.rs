//! Writes the grid definitions and network into a folder: `cargo run -p networks --example gen_grid -- DIR NETCONVERT`.
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(dir), Some(tool)) = (args.get(1), args.get(2)) else {
        eprintln!("usage: gen_grid DIR NETCONVERT");
        std::process::exit(2);
    };
    std::fs::create_dir_all(dir).ok();
    match networks::grid5x5::generate_into(std::path::Path::new(dir), std::path::Path::new(tool)) {
        Ok(p) => println!("{}", p.display()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
