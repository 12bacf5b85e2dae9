//! Who may open a session: the shared bearer token (`--token-file`: any robot)
//! and per-robot tokens (`--robot-tokens`: a token opens only its own robot's
//! sessions and runs). The robot file holds hashes, never tokens, and is
//! re-read on SIGHUP.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use semlink_proto::manifest::{hex_to_bytes, sha256_hex};
use tonic::metadata::MetadataMap;

use crate::{CloudError, CloudResult};

/// Equal-length byte strings compared in constant time, so a prefix cannot be probed.
fn same_bytes(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// `robot_id sha256_hex_of_token` per line; `#` starts a comment.
#[derive(Debug, Default, Clone)]
pub struct RobotTokens {
    /// Robot and the lowercase hex SHA-256 of its token.
    entries: Vec<(String, String)>,
}

impl RobotTokens {
    /// Errors name the line, so an operator can fix the file.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut entries: Vec<(String, String)> = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split_whitespace().collect();
            let [robot, hash] = fields[..] else {
                return Err(format!(
                    "line {}: expected two fields `robot_id sha256_hex`, got {}",
                    n + 1,
                    fields.len()
                ));
            };
            let given = hash;
            let hash = given.to_ascii_lowercase();
            if hex_to_bytes(&hash).is_none_or(|h| h.len() != 32) {
                return Err(format!(
                    "line {}: `{given}` is not a SHA-256 (64 hex digits); \
                         write `sha256sum` of the token, not the token",
                    n + 1
                ));
            }
            if entries.iter().any(|(_, h)| *h == hash) {
                return Err(format!(
                    "line {}: this token hash is already given to another robot",
                    n + 1
                ));
            }
            entries.push((robot.to_string(), hash));
        }
        Ok(Self { entries })
    }

    pub fn load(path: &Path) -> CloudResult<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))?;
        Self::parse(&text).map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The robot whose token this is.
    fn robot_of(&self, token: &str) -> Option<&str> {
        let hash = sha256_hex(token.as_bytes());
        // Every entry is compared, so the time says nothing about which matched.
        let mut found = None;
        for (robot, h) in &self.entries {
            if same_bytes(hash.as_bytes(), h.as_bytes()) {
                found = Some(robot.as_str());
            }
        }
        found
    }
}

/// What a presented token opens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Access {
    /// The shared token: every robot.
    AnyRobot,
    /// A robot's own token.
    Robot(String),
}

#[derive(Clone, Default)]
pub struct TokenAuth {
    shared: Option<Vec<u8>>,
    robots: Option<Arc<RwLock<RobotTokens>>>,
    robots_file: Option<PathBuf>,
}

impl TokenAuth {
    /// Only the shared token (`None` when it is blank).
    pub fn new(token: &str) -> Option<Self> {
        let token = token.trim();
        (!token.is_empty()).then(|| Self {
            shared: Some(token.as_bytes().to_vec()),
            ..Self::default()
        })
    }

    /// A shared token, a robot-token file, or both; at least one.
    pub fn from_config(shared: Option<&str>, robot_tokens: Option<&Path>) -> CloudResult<Self> {
        let mut auth = match shared {
            Some(t) => Self::new(t)
                .ok_or_else(|| CloudError::Internal("the shared token is empty".into()))?,
            None => Self::default(),
        };
        if let Some(path) = robot_tokens {
            auth.robots = Some(Arc::new(RwLock::new(RobotTokens::load(path)?)));
            auth.robots_file = Some(path.to_path_buf());
        }
        if auth.shared.is_none() && auth.robots.is_none() {
            return Err(CloudError::Internal(
                "no token: give --token-file, --robot-tokens or both".into(),
            ));
        }
        Ok(auth)
    }

    /// Re-reads the robot-token file (SIGHUP). On an error the tokens in use
    /// stay as they were. Returns how many robots it now holds, `None` when
    /// there is no robot-token file.
    pub fn reload(&self) -> CloudResult<Option<usize>> {
        let (Some(robots), Some(path)) = (&self.robots, &self.robots_file) else {
            return Ok(None);
        };
        let fresh = RobotTokens::load(path)?;
        let n = fresh.len();
        *robots.write().unwrap_or_else(|e| e.into_inner()) = fresh;
        Ok(Some(n))
    }

    fn access(&self, token: &str) -> Option<Access> {
        let token = token.trim();
        if token.is_empty() {
            return None;
        }
        if self
            .shared
            .as_ref()
            .is_some_and(|s| same_bytes(token.as_bytes(), s))
        {
            return Some(Access::AnyRobot);
        }
        let robots = self.robots.as_ref()?;
        let robots = robots.read().unwrap_or_else(|e| e.into_inner());
        robots.robot_of(token).map(|r| Access::Robot(r.to_string()))
    }

    /// `authorization: Bearer <token>` from the request metadata, else the
    /// token carried in the session hello; a wrong header is not rescued by
    /// the hello.
    fn presented<'a>(metadata: &'a MetadataMap, hello_token: &'a str) -> &'a str {
        let from_header = metadata
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        from_header.unwrap_or(hello_token)
    }

    /// May this session speak for `robot_id`? Unauthenticated for an unknown
    /// token, PermissionDenied for another robot's token.
    pub fn authorize(
        &self,
        metadata: &MetadataMap,
        hello_token: &str,
        robot_id: &str,
    ) -> CloudResult<Access> {
        match self.access(Self::presented(metadata, hello_token)) {
            None => Err(CloudError::Unauthenticated),
            Some(Access::Robot(r)) if r != robot_id => Err(CloudError::PermissionDenied(format!(
                "this token is robot `{r}`'s; it does not open robot `{robot_id}`"
            ))),
            Some(access) => Ok(access),
        }
    }

    /// What a token presented over HTTP opens: the `authorization: Bearer` header,
    /// else a `token` query parameter (a browser's EventSource cannot set headers).
    pub fn http_access(&self, header: Option<&str>, query_token: Option<&str>) -> Option<Access> {
        let token = header
            .and_then(|v| v.strip_prefix("Bearer "))
            .or(query_token)?;
        self.access(token)
    }

    /// Any valid token, from an HTTP `authorization` header value.
    pub fn check_header(&self, value: Option<&str>) -> bool {
        value
            .and_then(|v| v.strip_prefix("Bearer "))
            .is_some_and(|t| self.access(t).is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bearer(token: &str) -> MetadataMap {
        let mut md = MetadataMap::new();
        md.insert("authorization", format!("Bearer {token}").parse().unwrap());
        md
    }

    #[test]
    fn header_then_hello() {
        let auth = TokenAuth::new("s3cret\n").unwrap();
        let md = MetadataMap::new();
        assert!(auth.authorize(&md, "", "r").is_err());
        assert_eq!(
            auth.authorize(&md, "s3cret", "r").unwrap(),
            Access::AnyRobot
        );
        assert!(auth.authorize(&bearer("s3cret"), "", "r").is_ok());
        assert!(
            auth.authorize(&bearer("s3creT"), "s3cret", "r").is_err(),
            "a wrong header is not rescued by the hello"
        );
        assert!(TokenAuth::new("  ").is_none());
    }

    #[test]
    fn a_robot_token_opens_only_its_robot() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("robots");
        let line = |robot: &str, token: &str| format!("{robot} {}\n", sha256_hex(token.as_bytes()));
        std::fs::write(&file, format!("# robots\n{}", line("r1", "tok-1"))).unwrap();
        let auth = TokenAuth::from_config(Some("shared"), Some(&file)).unwrap();
        let md = MetadataMap::new();
        assert_eq!(
            auth.authorize(&bearer("tok-1"), "", "r1").unwrap(),
            Access::Robot("r1".into())
        );
        let denied = auth.authorize(&bearer("tok-1"), "", "r2").unwrap_err();
        assert!(
            matches!(denied, CloudError::PermissionDenied(_)),
            "{denied}"
        );
        assert!(matches!(
            auth.authorize(&md, "tok-2", "r2"),
            Err(CloudError::Unauthenticated)
        ));
        assert!(auth.authorize(&md, "shared", "r2").is_ok());
        assert!(auth.check_header(Some("Bearer tok-1")));

        // SIGHUP: the new file is taken; a broken one leaves the tokens as they were.
        std::fs::write(&file, line("r1", "tok-1") + &line("r2", "tok-2")).unwrap();
        assert_eq!(auth.reload().unwrap(), Some(2));
        assert!(auth.authorize(&md, "tok-2", "r2").is_ok());
        std::fs::write(&file, "r3 not-a-hash\n").unwrap();
        let e = auth.reload().unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("SHA-256"), "{e}");
        assert!(auth.authorize(&md, "tok-2", "r2").is_ok());
    }

    #[test]
    fn bad_robot_files_are_named() {
        for (text, want) in [
            ("r1\n", "got 1"),
            ("r1 abc def\n", "got 3"),
            ("r1 tok-1\n", "SHA-256"),
            (
                "r1 aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa\n\
                 r2 AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA\n",
                "line 2",
            ),
        ] {
            let e = RobotTokens::parse(text).unwrap_err();
            assert!(e.contains(want), "{text:?}: {e}");
        }
        assert!(TokenAuth::from_config(None, None).is_err());
    }
}
