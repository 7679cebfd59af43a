//! Bearer tokens: kept only as SHA-256 digests, matched in constant time.
//!
//! The header is exactly `authorization: Bearer <token>`: the scheme `Bearer`, one space, and a
//! token of the RFC 6750 characters (`A–Z a–z 0–9 - . _ ~ + /`, then `=` padding). Nothing is
//! trimmed: a token with a stray space or line break is refused, not silently repaired.
//!
//! A presented token is hashed and its digest compared with every configured digest, each
//! comparison in constant time and all of them always made, so neither the length of a token nor
//! which entry it is close to shows in the time a refusal takes.

use subtle::ConstantTimeEq;

use super::Principal;

/// A SHA-256 digest of a token.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Digest([u8; 32]);

impl std::fmt::Debug for Digest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // A digest is not the secret, but a log has no use for it either.
        f.write_str("Digest(…)")
    }
}

impl Digest {
    /// The digest of `token`'s bytes.
    pub fn of(token: &str) -> Self {
        let d = ring::digest::digest(&ring::digest::SHA256, token.as_bytes());
        let mut out = [0u8; 32];
        out.copy_from_slice(d.as_ref());
        Digest(out)
    }

    /// A digest written as 64 hexadecimal digits (either case), as `sha256sum` prints it.
    ///
    /// # Errors
    /// A message saying what is wrong with `hex`.
    pub fn from_hex(hex: &str) -> Result<Self, String> {
        if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!(
                "a SHA-256 digest is 64 hexadecimal digits, got {} characters",
                hex.chars().count()
            ));
        }
        let mut out = [0u8; 32];
        for (i, o) in out.iter_mut().enumerate() {
            *o = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
                .map_err(|e| format!("bad hexadecimal digit: {e}"))?;
        }
        Ok(Digest(out))
    }
}

/// Whether `token` is made of the characters RFC 6750 allows in a bearer token.
pub fn is_token68(token: &str) -> bool {
    let body = token.trim_end_matches('=');
    !body.is_empty()
        && body
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-._~+/".contains(&b))
}

/// One configured token: its name, its digest and what it may do.
#[derive(Debug, Clone)]
pub struct Credential {
    digest: Digest,
    principal: Principal,
}

impl Credential {
    /// A credential for the token whose digest is `digest`.
    pub fn new(digest: Digest, principal: Principal) -> Self {
        Credential { digest, principal }
    }

    /// Who this token is.
    pub fn principal(&self) -> &Principal {
        &self.principal
    }
}

/// Why a call was not authenticated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    /// No `authorization` header.
    #[error("missing bearer token; send `authorization: Bearer <token>`")]
    Missing,
    /// A header that is not `Bearer <token>` with a well-formed token.
    #[error(
        "malformed authorization header; expected exactly `Bearer <token>` (one space, no padding)"
    )]
    Malformed,
    /// A well-formed token that no configured digest matches.
    #[error("unknown bearer token")]
    Unknown,
}

/// The configured tokens. Empty: authentication is off and every caller is
/// [`Principal::anonymous`].
#[derive(Debug, Clone, Default)]
pub struct Credentials {
    entries: Vec<Credential>,
}

impl Credentials {
    /// The credentials `entries`.
    ///
    /// # Errors
    /// A message naming two entries that share a name or a token.
    pub fn new(entries: Vec<Credential>) -> Result<Self, String> {
        for (i, a) in entries.iter().enumerate() {
            for b in &entries[i + 1..] {
                if a.principal.name == b.principal.name {
                    return Err(format!("two tokens are named {:?}", a.principal.name));
                }
                if a.digest == b.digest {
                    return Err(format!(
                        "tokens {:?} and {:?} are the same secret",
                        a.principal.name, b.principal.name
                    ));
                }
            }
        }
        Ok(Credentials { entries })
    }

    /// Whether authentication is off.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The configured tokens' principals, in configuration order.
    pub fn principals(&self) -> impl Iterator<Item = &Principal> {
        self.entries.iter().map(|c| &c.principal)
    }

    /// The caller presenting the `authorization` header value `header` (`None`: no header).
    ///
    /// # Errors
    /// [`AuthError`] saying whether the header is missing, malformed or unknown.
    pub fn authenticate(&self, header: Option<&[u8]>) -> Result<Principal, AuthError> {
        if self.entries.is_empty() {
            return Ok(Principal::anonymous());
        }
        let header = header.ok_or(AuthError::Missing)?;
        let token = std::str::from_utf8(header)
            .ok()
            .and_then(|h| h.strip_prefix("Bearer "))
            .filter(|t| is_token68(t))
            .ok_or(AuthError::Malformed)?;
        let presented = Digest::of(token);
        // Every entry is compared, whatever matched before: no early exit.
        let mut found: Option<&Credential> = None;
        for c in &self.entries {
            if bool::from(presented.0.ct_eq(&c.digest.0)) {
                found = Some(c);
            }
        }
        found.map(|c| c.principal.clone()).ok_or(AuthError::Unknown)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::access::{Permission, Permissions, Robots};

    fn cred(name: &str, token: &str) -> Credential {
        Credential::new(
            Digest::of(token),
            Principal {
                name: name.into(),
                robots: Robots::from_names(["paper"]),
                permissions: Permissions::of([Permission::Use]),
            },
        )
    }

    #[test]
    fn digest_matches_sha256sum_and_hex_round_trips() {
        // printf %s abc | sha256sum
        let want = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
        assert_eq!(Digest::of("abc"), Digest::from_hex(want).unwrap());
        assert_eq!(
            Digest::from_hex(&want.to_uppercase()).unwrap(),
            Digest::of("abc")
        );
        assert!(Digest::from_hex(&want[..63]).is_err());
        assert!(Digest::from_hex(&format!("{}g", &want[..63])).is_err());
        assert_eq!(format!("{:?}", Digest::of("abc")), "Digest(…)");
    }

    #[test]
    fn the_header_is_taken_exactly_as_sent() {
        let c =
            Credentials::new(vec![cred("op", "s3cret-op"), cred("adm", "s3cret/adm==")]).unwrap();
        let auth = |h: &str| c.authenticate(Some(h.as_bytes()));
        assert_eq!(auth("Bearer s3cret-op").unwrap().name, "op");
        assert_eq!(auth("Bearer s3cret/adm==").unwrap().name, "adm");
        for bad in [
            "Bearer  s3cret-op",
            "Bearer s3cret-op ",
            "Bearer s3cret-op\n",
            "bearer s3cret-op",
            "Bearer",
            "Bearer ",
            "Bearer ==",
            "s3cret-op",
        ] {
            assert_eq!(auth(bad), Err(AuthError::Malformed), "{bad:?}");
        }
        assert_eq!(auth("Bearer s3cret-o"), Err(AuthError::Unknown));
        assert_eq!(c.authenticate(None), Err(AuthError::Missing));
        assert_eq!(
            c.authenticate(Some(b"Bearer \xff")),
            Err(AuthError::Malformed)
        );
    }

    #[test]
    fn duplicate_names_or_secrets_are_refused_and_no_tokens_means_anonymous() {
        let e = Credentials::new(vec![cred("a", "x"), cred("a", "y")]).unwrap_err();
        assert!(e.contains("named \"a\""), "{e}");
        let e = Credentials::new(vec![cred("a", "x"), cred("b", "x")]).unwrap_err();
        assert!(e.contains("same secret"), "{e}");
        let open = Credentials::default();
        assert!(open.is_empty());
        assert_eq!(open.authenticate(None).unwrap(), Principal::anonymous());
    }
}
