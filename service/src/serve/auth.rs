//! User/password authentication of the service's Zenoh session (the
//! `[auth]` table of the config file): the users an embedded router
//! accepts, and the user the service presents when it connects to a
//! router. Access control by role (`access_control`, [`crate::acl`]) names
//! these users; `docs/DEPLOY.md`, "Access control by role".

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::ServeConfigError;

/// The `[auth]` table: every field optional, none set by default (no
/// authentication).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// A file of `user:password` lines, one per user allowed to connect
    /// (Zenoh's `transport/auth/usrpwd/dictionary_file`); every node that
    /// connects to the service must then authenticate.
    pub users_file: Option<PathBuf>,
    /// The user this service presents when it connects to a router or peer.
    pub user: Option<String>,
    /// A file whose first line is `user`'s password.
    pub password_file: Option<PathBuf>,
}

fn error(option: &str, message: String) -> ServeConfigError {
    ServeConfigError::new(format!("auth.{option}"), message)
}

fn read_password(path: &Path) -> Result<String, ServeConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ServeConfigError::caused_by("auth.password_file", format!("cannot read {}", path.display()), e)
    })?;
    let password = text.lines().next().unwrap_or_default().trim();
    if password.is_empty() {
        return Err(error(
            "password_file",
            format!("{} is empty; its first line is the password", path.display()),
        ));
    }
    Ok(password.to_owned())
}

impl AuthConfig {
    /// Checks that `user` and `password_file` come together and that the
    /// user name can be written in a users file (no `:`).
    pub fn validate(&self) -> Result<(), ServeConfigError> {
        match (&self.user, &self.password_file) {
            (Some(user), Some(_)) if user.is_empty() || user.contains(':') || user.trim() != user => {
                Err(error(
                    "user",
                    format!("`{user}` cannot be a user name: no ':', no surrounding spaces"),
                ))
            }
            (Some(_), None) => Err(error(
                "password_file",
                "a user needs its password file".to_owned(),
            )),
            (None, Some(_)) => Err(error("user", "a password file needs its user".to_owned())),
            _ => Ok(()),
        }
    }

    /// The Zenoh settings (key, JSON5 value) of these options; reads the
    /// password file.
    pub fn zenoh_settings(&self) -> Result<Vec<(&'static str, String)>, ServeConfigError> {
        self.validate()?;
        let json = |s: &str| serde_json::Value::from(s).to_string();
        let mut settings = Vec::new();
        if let Some(users) = &self.users_file {
            if let Err(e) = std::fs::metadata(users) {
                return Err(ServeConfigError::caused_by(
                    "auth.users_file",
                    format!("cannot read {}", users.display()),
                    e,
                ));
            }
            settings.push((
                "transport/auth/usrpwd/dictionary_file",
                json(&users.to_string_lossy()),
            ));
        }
        if let (Some(user), Some(path)) = (&self.user, &self.password_file) {
            settings.push(("transport/auth/usrpwd/user", json(user)));
            settings.push(("transport/auth/usrpwd/password", json(&read_password(path)?)));
        }
        Ok(settings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_options_no_settings_and_a_user_needs_a_password() {
        assert_eq!(AuthConfig::default().zenoh_settings(), Ok(Vec::new()));
        let lonely = AuthConfig {
            user: Some("svc".into()),
            ..AuthConfig::default()
        };
        assert_eq!(lonely.validate().unwrap_err().option, "auth.password_file");
        let colon = AuthConfig {
            user: Some("a:b".into()),
            password_file: Some("pw".into()),
            ..AuthConfig::default()
        };
        assert_eq!(colon.validate().unwrap_err().option, "auth.user");
    }

    #[test]
    fn the_password_is_the_first_line_of_its_file() {
        let dir = std::env::temp_dir().join(format!("sideslip-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("pw");
        std::fs::write(&path, "s3cret\nignored\n").unwrap();
        let auth = AuthConfig {
            user: Some("svc".into()),
            password_file: Some(path.clone()),
            ..AuthConfig::default()
        };
        let settings = auth.zenoh_settings().unwrap();
        assert!(settings.contains(&("transport/auth/usrpwd/password", "\"s3cret\"".to_owned())));
        std::fs::write(&path, "\n").unwrap();
        assert!(auth
            .zenoh_settings()
            .unwrap_err()
            .to_string()
            .contains("is empty"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
