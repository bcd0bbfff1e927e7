//! The byte layout of saved engine states (fmi2SerializeFMUstate): a
//! little-endian writer and its reader, shared by every engine's state
//! image. Each image starts with its own magic bytes, which carry the
//! layout's version (`TKRF1` for an FMU instance, `TKRS2` for a test-frame
//! protocol, `TKRR1` for the knee rig), so an image of another layout or version is refused.

/// Little-endian reader over a state image.
pub struct Reader<'a> {
    pub b: &'a [u8],
    pub i: usize,
}

impl<'a> Reader<'a> {
    pub fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.b.get(self.i..self.i.checked_add(n)?)?;
        self.i += n;
        Some(s)
    }
    pub fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|s| s[0])
    }
    pub fn f(&mut self) -> Option<f64> {
        self.take(8)
            .map(|s| f64::from_le_bytes(s.try_into().unwrap_or([0; 8])))
    }
    pub fn n(&mut self) -> Option<usize> {
        self.take(8)
            .map(|s| u64::from_le_bytes(s.try_into().unwrap_or([0; 8])) as usize)
    }
    /// An optional text written by [`Writer::text`] (`None`: corrupt).
    pub fn text(&mut self) -> Option<Option<String>> {
        match self.u8()? {
            0 => Some(None),
            1 => {
                let len = self.n()?;
                let s = self.take(len)?;
                Some(Some(String::from_utf8_lossy(s).to_string()))
            }
            _ => None,
        }
    }
    /// A length-prefixed list of f64 (a length beyond the image is corrupt).
    pub fn floats(&mut self) -> Option<Vec<f64>> {
        let len = self.n()?;
        if len > self.b.len() {
            return None;
        }
        (0..len).map(|_| self.f()).collect()
    }
}

/// Little-endian writer of a state image, the inverse of [`Reader`].
pub struct Writer(pub Vec<u8>);

impl Writer {
    /// An image starting with its `magic` bytes.
    pub fn new(magic: &[u8]) -> Writer {
        Writer(magic.to_vec())
    }
    pub fn u8(&mut self, x: u8) {
        self.0.push(x);
    }
    pub fn f(&mut self, x: f64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    pub fn n(&mut self, x: usize) {
        self.0.extend_from_slice(&(x as u64).to_le_bytes());
    }
    /// A length-prefixed list of f64.
    pub fn floats(&mut self, v: &[f64]) {
        self.n(v.len());
        for x in v {
            self.f(*x);
        }
    }
    /// An optional text: 0, or 1 and the length-prefixed UTF-8 bytes.
    pub fn text(&mut self, s: Option<&str>) {
        match s {
            None => self.u8(0),
            Some(s) => {
                self.u8(1);
                self.n(s.len());
                self.0.extend_from_slice(s.as_bytes());
            }
        }
    }
}
