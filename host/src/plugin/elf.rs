//! A plugin file is checked as an ELF shared object for this machine before `dlopen` sees it:
//! the dynamic loader maps a truncated library and the process dies of SIGBUS when it touches
//! the missing pages, and a library for another architecture fails with a misleading
//! "No such file or directory". Reading the headers first turns both into a message.
use std::path::Path;

/// Why a file is not a loadable shared library for this machine.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ElfError {
    #[error("not an ELF file (it does not start with \\x7fELF)")]
    NotElf,
    #[error("a {0}-bit ELF file; this host is 64-bit")]
    Class(u8),
    #[error("an ELF file for {found}; this host runs on {host}")]
    Machine { found: String, host: &'static str },
    #[error("an ELF {0}, not a shared library")]
    Type(&'static str),
    #[error("truncated: {what} ends at byte {end}, the file has {len}")]
    Truncated { what: String, end: u64, len: u64 },
    #[error("big-endian; this host is little-endian")]
    Endian,
}

const ET_DYN: u16 = 3;
const PT_LOAD: u32 = 1;

fn machine_name(m: u16) -> String {
    match m {
        3 => "x86 (32-bit)".into(),
        40 => "ARM (32-bit)".into(),
        62 => "x86-64".into(),
        183 => "aarch64".into(),
        243 => "RISC-V".into(),
        other => format!("machine type {other}"),
    }
}

/// This host's ELF machine type.
fn host_machine() -> (u16, &'static str) {
    match std::env::consts::ARCH {
        "x86_64" => (62, "x86-64"),
        "aarch64" => (183, "aarch64"),
        "riscv64" => (243, "RISC-V"),
        other => (0, other),
    }
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}
fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3], b[at + 4], b[at + 5], b[at + 6], b[at + 7]])
}

/// Checks the ELF header and that every loadable segment and the section header table lie
/// within the file.
pub fn check_bytes(b: &[u8]) -> Result<(), ElfError> {
    let len = b.len() as u64;
    let truncated = |what: &str, end: u64| ElfError::Truncated { what: what.into(), end, len };
    if b.len() < 4 || &b[..4] != b"\x7fELF" {
        return Err(ElfError::NotElf);
    }
    if b.len() < 64 {
        return Err(truncated("the ELF header", 64));
    }
    if b[4] != 2 {
        return Err(ElfError::Class(if b[4] == 1 { 32 } else { b[4] }));
    }
    if b[5] != 1 {
        return Err(ElfError::Endian);
    }
    let (want, host) = host_machine();
    let machine = u16_at(b, 18);
    if want != 0 && machine != want {
        return Err(ElfError::Machine { found: machine_name(machine), host });
    }
    match u16_at(b, 16) {
        ET_DYN => {}
        1 => return Err(ElfError::Type("object file")),
        2 => return Err(ElfError::Type("executable")),
        4 => return Err(ElfError::Type("core dump")),
        _ => return Err(ElfError::Type("file of unknown type")),
    }
    let (phoff, phentsize, phnum) = (u64_at(b, 32), u64::from(u16_at(b, 54)), u64::from(u16_at(b, 56)));
    let (shoff, shentsize, shnum) = (u64_at(b, 40), u64::from(u16_at(b, 58)), u64::from(u16_at(b, 60)));
    let ph_end = phoff.saturating_add(phentsize.saturating_mul(phnum));
    if ph_end > len || (phnum > 0 && phentsize < 56) {
        return Err(truncated("the program header table", ph_end));
    }
    for i in 0..phnum {
        let at = (phoff + i * phentsize) as usize;
        if u32_at(b, at) != PT_LOAD {
            continue;
        }
        let (offset, filesz) = (u64_at(b, at + 8), u64_at(b, at + 32));
        let end = offset.saturating_add(filesz);
        if end > len {
            return Err(truncated(&format!("loadable segment {i}"), end));
        }
    }
    let sh_end = shoff.saturating_add(shentsize.saturating_mul(shnum));
    if shnum > 0 && sh_end > len {
        return Err(truncated("the section header table", sh_end));
    }
    Ok(())
}

/// [`check_bytes`] on a file's headers and segments (reads the whole file: plugins are megabytes).
pub fn check_file(path: &Path) -> Result<(), std::io::Error> {
    let bytes = std::fs::read(path)?;
    check_bytes(&bytes).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// This test binary itself is an ELF file of this machine (an executable, so ET_DYN is
    /// patched in where the binary is position-independent or not).
    fn own_elf() -> Vec<u8> {
        let mut b = std::fs::read(std::env::current_exe().unwrap()).unwrap();
        b[16] = ET_DYN as u8;
        b[17] = 0;
        b
    }

    #[test]
    fn a_whole_file_passes_and_damaged_ones_say_what_is_wrong() {
        let b = own_elf();
        check_bytes(&b).unwrap();
        assert_eq!(check_bytes(b"not elf"), Err(ElfError::NotElf));
        assert!(matches!(check_bytes(&b[..b.len() / 2]), Err(ElfError::Truncated { .. })));
        assert!(matches!(check_bytes(&b[..40]), Err(ElfError::Truncated { .. })));
        let mut arm = b.clone();
        arm[18..20].copy_from_slice(&(if host_machine().0 == 183 { 62u16 } else { 183u16 }).to_le_bytes());
        let e = check_bytes(&arm).unwrap_err();
        assert!(matches!(e, ElfError::Machine { .. }), "{e}");
        let mut exe = b.clone();
        exe[16] = 2;
        assert_eq!(check_bytes(&exe), Err(ElfError::Type("executable")));
        let mut small = b.clone();
        small[4] = 1;
        assert_eq!(check_bytes(&small), Err(ElfError::Class(32)));
    }
}
