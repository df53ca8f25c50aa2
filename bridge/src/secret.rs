//! The credentials file: `user:password` lines, readable by its owner only (as
//! ssh treats a private key), read from a file so that a secret never appears on
//! a command line, in a process list or in a log.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    #[error("credentials file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("secret file {path} is readable by others (mode {mode:o}): `chmod 600 {path}`")]
    Exposed { path: PathBuf, mode: u32 },
    #[error("credentials file {path}, line {line}: expected `user:password`, both non-empty")]
    Malformed { path: PathBuf, line: usize },
    #[error("credentials file {path} holds no `user:password` line")]
    Empty { path: PathBuf },
}

/// One user and password. The password is kept out of `Debug`.
#[derive(Clone, PartialEq, Eq)]
pub struct Credentials {
    pub user: String,
    pub password: String,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Credentials {{ user: {:?}, password: *** }}", self.user)
    }
}

/// Every `user:password` line of `path` (blank lines skipped), after checking
/// that only its owner can read it. The listening side hands the same file to
/// Zenoh, which reads it the same way (so no comments).
pub fn read(path: &Path) -> Result<Vec<Credentials>, SecretError> {
    check_private(path)?;
    let text = std::fs::read_to_string(path).map_err(|source| SecretError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut entries = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let malformed = || SecretError::Malformed {
            path: path.to_path_buf(),
            line: i + 1,
        };
        let (user, password) = line.split_once(':').ok_or_else(malformed)?;
        let (user, password) = (user.trim(), password.trim());
        // Zenoh's dictionary splits at the first ':' too: a user with one would
        // not be the user it reads.
        if user.is_empty() || password.is_empty() {
            return Err(malformed());
        }
        entries.push(Credentials {
            user: user.to_string(),
            password: password.to_string(),
        });
    }
    if entries.is_empty() {
        return Err(SecretError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(entries)
}

/// Refuses a secret (a credentials file, a TLS private key) that anyone but
/// its owner may read.
pub fn check_private(path: &Path) -> Result<(), SecretError> {
    let mode = std::fs::metadata(path)
        .map_err(|source| SecretError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .permissions()
        .mode()
        & 0o777;
    if mode & 0o077 != 0 {
        return Err(SecretError::Exposed {
            path: path.to_path_buf(),
            mode,
        });
    }
    Ok(())
}

/// The credentials an actor host presents: the file's first line.
pub fn read_one(path: &Path) -> Result<Credentials, SecretError> {
    Ok(read(path)?.swap_remove(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(mode: u32, text: &str) -> tempfile::NamedTempFile {
        let file = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(file.path(), text).unwrap();
        std::fs::set_permissions(file.path(), std::fs::Permissions::from_mode(mode)).unwrap();
        file
    }

    #[test]
    fn reads_lines_and_skips_blank_ones() {
        let file = write(0o600, "alice:s3cret\n\n bob : pw \n");
        let entries = read(file.path()).unwrap();
        assert_eq!(entries.len(), 2);
        assert_eq!(entries[1].user, "bob");
        assert_eq!(entries[1].password, "pw");
        assert!(!format!("{:?}", entries[0]).contains("s3cret"));
    }

    #[test]
    fn refuses_a_file_others_can_read() {
        let file = write(0o644, "alice:s3cret\n");
        let err = read(file.path()).unwrap_err();
        assert!(err.to_string().contains("chmod 600"), "{err}");
    }

    #[test]
    fn refuses_malformed_and_empty_files() {
        let file = write(0o600, "alice:s3cret\nbob\n");
        assert!(matches!(
            read(file.path()),
            Err(SecretError::Malformed { line: 2, .. })
        ));
        let file = write(0o600, "alice:\n");
        assert!(matches!(
            read(file.path()),
            Err(SecretError::Malformed { .. })
        ));
        let file = write(0o600, "\n\n");
        assert!(matches!(read(file.path()), Err(SecretError::Empty { .. })));
        let missing = Path::new("/nonexistent/secret");
        assert!(matches!(read(missing), Err(SecretError::Io { .. })));
    }
}
