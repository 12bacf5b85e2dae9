//! Bearer-token check for the uplink.

use tonic::metadata::MetadataMap;

/// The expected token, compared in constant time so its prefix cannot be probed.
#[derive(Clone)]
pub struct TokenAuth {
    token: Vec<u8>,
}

impl TokenAuth {
    pub fn new(token: &str) -> Option<Self> {
        let token = token.trim();
        (!token.is_empty()).then(|| Self {
            token: token.as_bytes().to_vec(),
        })
    }

    /// `authorization: Bearer <token>` from the request metadata, else the
    /// token carried in the session hello.
    pub fn check(&self, metadata: &MetadataMap, hello_token: &str) -> bool {
        let from_header = metadata
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        match from_header {
            Some(t) => self.matches(t.trim()),
            None => !hello_token.is_empty() && self.matches(hello_token),
        }
    }

    /// An HTTP `authorization` header value.
    pub fn check_header(&self, value: Option<&str>) -> bool {
        value
            .and_then(|v| v.strip_prefix("Bearer "))
            .is_some_and(|t| self.matches(t.trim()))
    }

    fn matches(&self, candidate: &str) -> bool {
        let c = candidate.as_bytes();
        if c.len() != self.token.len() {
            return false;
        }
        c.iter()
            .zip(&self.token)
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_then_hello() {
        let auth = TokenAuth::new("s3cret\n").unwrap();
        let mut md = MetadataMap::new();
        assert!(!auth.check(&md, ""));
        assert!(auth.check(&md, "s3cret"));
        md.insert("authorization", "Bearer s3cret".parse().unwrap());
        assert!(auth.check(&md, ""));
        md.insert("authorization", "Bearer s3creT".parse().unwrap());
        assert!(
            !auth.check(&md, "s3cret"),
            "a wrong header is not rescued by the hello"
        );
        assert!(TokenAuth::new("  ").is_none());
    }
}
