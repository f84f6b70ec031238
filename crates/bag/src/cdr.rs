//! Plain CDR (XCDR1, the encoding of ROS 2's rmw) for the few message
//! types a bag is read for: a 4-byte encapsulation header (`00 01`
//! little-endian, `00 00` big-endian, options ignored), then every
//! primitive aligned to its own size counted from the end of the header.

/// Why a message could not be decoded.
pub type CdrResult<T> = std::result::Result<T, String>;

pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    pub fn new(bytes: &'a [u8]) -> CdrResult<CdrReader<'a>> {
        if bytes.len() < 4 {
            return Err(format!(
                "{} bytes, shorter than the CDR header",
                bytes.len()
            ));
        }
        let little = match (bytes[0], bytes[1]) {
            (0, 1) => true,
            (0, 0) => false,
            (a, b) => {
                return Err(format!(
                    "encapsulation {a:02x} {b:02x} is not plain CDR (00 00 or 00 01)"
                ));
            }
        };
        Ok(CdrReader {
            body: &bytes[4..],
            pos: 0,
            little,
        })
    }

    fn take(&mut self, n: usize, what: &str) -> CdrResult<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.body.len());
        match end {
            Some(end) => {
                let s = &self.body[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(format!(
                "message ends at byte {} while reading {what} ({n} bytes at {})",
                self.body.len() + 4,
                self.pos + 4
            )),
        }
    }

    fn align(&mut self, n: usize) {
        self.pos = self.pos.div_ceil(n) * n;
    }

    fn array<const N: usize>(&mut self, what: &str) -> CdrResult<[u8; N]> {
        self.align(N);
        let s = self.take(N, what)?;
        let mut a: [u8; N] = s.try_into().expect("N bytes");
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    pub fn u8(&mut self, what: &str) -> CdrResult<u8> {
        Ok(self.take(1, what)?[0])
    }

    pub fn bool(&mut self, what: &str) -> CdrResult<bool> {
        Ok(self.u8(what)? != 0)
    }

    pub fn u32(&mut self, what: &str) -> CdrResult<u32> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    pub fn i32(&mut self, what: &str) -> CdrResult<i32> {
        Ok(i32::from_le_bytes(self.array(what)?))
    }

    pub fn f64(&mut self, what: &str) -> CdrResult<f64> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }

    /// A sequence length, checked against the bytes left (each element
    /// takes at least `min_size` bytes) so that a corrupt count cannot
    /// make the caller reserve gigabytes.
    pub fn len(&mut self, what: &str, min_size: usize) -> CdrResult<usize> {
        let n = self.u32(what)? as usize;
        let left = self.body.len() - self.pos;
        if n.saturating_mul(min_size.max(1)) > left {
            return Err(format!(
                "{what}: {n} elements announced, but only {left} bytes are left"
            ));
        }
        Ok(n)
    }

    pub fn string(&mut self, what: &str) -> CdrResult<String> {
        let n = self.len(what, 1)?;
        let bytes = self.take(n, what)?;
        // The length counts the terminating NUL; tolerate writers without it.
        let bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        String::from_utf8(bytes.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }

    pub fn bytes(&mut self, what: &str) -> CdrResult<&'a [u8]> {
        let n = self.len(what, 1)?;
        self.take(n, what)
    }
}

/// Writes little-endian CDR (what rclcpp writes on x86 and ARM).
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    pub fn with_capacity(n: usize) -> CdrWriter {
        let mut buf = Vec::with_capacity(n + 4);
        buf.extend_from_slice(&[0, 1, 0, 0]);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        let body = self.buf.len() - 4;
        let pad = body.div_ceil(n) * n - body;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }

    /// Room for `n` bytes of a uint8 sequence written in place (its length
    /// first): the caller fills the returned slice.
    pub fn bytes_in_place(&mut self, n: usize) -> &mut [u8] {
        self.u32(n as u32);
        let start = self.buf.len();
        self.buf.resize(start + n, 0);
        &mut self.buf[start..]
    }

    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}
