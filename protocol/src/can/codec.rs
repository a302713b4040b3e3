//! How each field travels: the payload writer and reader, and one codec per kind of field
//! (its wire type, its checks on encode and decode, its DBC value table).

use super::*;

pub(super) struct Writer {
    pub(super) buf: [u8; 8],
    pub(super) at: usize,
}

impl Writer {
    pub(super) fn new() -> Self {
        Self { buf: [0; 8], at: 0 }
    }
    pub(super) fn put(&mut self, bytes: &[u8]) -> &mut Self {
        self.buf[self.at..self.at + bytes.len()].copy_from_slice(bytes);
        self.at += bytes.len();
        self
    }
    pub(super) fn u8(&mut self, v: u8) -> &mut Self {
        self.put(&[v])
    }
    pub(super) fn u16(&mut self, v: u16) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    pub(super) fn u32(&mut self, v: u32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    pub(super) fn i32(&mut self, v: i32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    pub(super) fn i16(&mut self, v: i16) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    pub(super) fn f32(&mut self, v: f32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
}

pub(super) struct Reader<'a> {
    pub(super) data: &'a [u8],
    pub(super) at: usize,
}

impl Reader<'_> {
    pub(super) fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.data[self.at..self.at + N]);
        self.at += N;
        out
    }
    pub(super) fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    pub(super) fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    pub(super) fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    pub(super) fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
    pub(super) fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    pub(super) fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

/// Where a field is, for error messages (and the frame's node id, for the one field that
/// travels in the id).
#[derive(Debug, Clone, Copy)]
pub(super) struct At {
    pub(super) message: &'static str,
    pub(super) field: &'static str,
    pub(super) node: u8,
}

impl At {
    fn out_of_range(self, value: impl ToString, range: &'static str) -> DecodeError {
        DecodeError::OutOfRange {
            message: self.message,
            field: self.field,
            value: value.to_string(),
            range,
        }
    }
}

/// How one field travels: its place in the payload, its checks (on encode and on decode), and
/// what the DBC says of it.
pub(super) trait Codec {
    type Value: Copy;
    /// The field's wire type; `None` for the node id, which travels in the frame id.
    const KIND: Option<FieldKind>;
    const BYTES: usize = match Self::KIND {
        None => 0,
        Some(FieldKind::U8) => 1,
        Some(FieldKind::U16 | FieldKind::I16) => 2,
        Some(FieldKind::U32 | FieldKind::I32 | FieldKind::F32) => 4,
    };
    fn put(v: Self::Value, w: &mut Writer, at: At) -> Result<(), EncodeError>;
    fn get(r: &mut Reader, at: At) -> Result<Self::Value, DecodeError>;
    /// The DBC's value table, for enumerations.
    fn values() -> Option<Vec<(u8, &'static str)>> {
        None
    }
    /// The node id, for the field that is one.
    fn node_id(_v: Self::Value) -> Option<u8> {
        None
    }
}

/// The node id: the addressee of a frame to a node, the sender of a frame from one.
pub(super) struct NodeId;
impl Codec for NodeId {
    type Value = u8;
    const KIND: Option<FieldKind> = None;
    fn put(_: u8, _: &mut Writer, _: At) -> Result<(), EncodeError> {
        Ok(())
    }
    fn get(_: &mut Reader, at: At) -> Result<u8, DecodeError> {
        Ok(at.node)
    }
    fn node_id(v: u8) -> Option<u8> {
        Some(v)
    }
}

/// An integer as it is, every value valid.
pub(super) struct Plain<T>(std::marker::PhantomData<T>);
macro_rules! plain {
    ($($t:ty => $kind:ident, $put:ident;)*) => {$(
        impl Codec for Plain<$t> {
            type Value = $t;
            const KIND: Option<FieldKind> = Some(FieldKind::$kind);
            fn put(v: $t, w: &mut Writer, _: At) -> Result<(), EncodeError> {
                w.$put(v);
                Ok(())
            }
            fn get(r: &mut Reader, _: At) -> Result<$t, DecodeError> {
                Ok(r.$put())
            }
        }
    )*};
}
plain! {
    u8 => U8, u8;
    u16 => U16, u16;
    u32 => U32, u32;
    i32 => I32, i32;
}

/// A byte kept for later use: sent as 0, ignored on receipt.
pub(super) struct Reserved;
impl Codec for Reserved {
    type Value = ();
    const KIND: Option<FieldKind> = Some(FieldKind::U8);
    fn put(_: (), w: &mut Writer, _: At) -> Result<(), EncodeError> {
        w.u8(0);
        Ok(())
    }
    fn get(r: &mut Reader, _: At) -> Result<(), DecodeError> {
        r.u8();
        Ok(())
    }
}

/// The protocol version, in every heartbeat: a node of another version is refused.
pub(super) struct Version;
impl Codec for Version {
    type Value = ();
    const KIND: Option<FieldKind> = Some(FieldKind::U8);
    fn put(_: (), w: &mut Writer, _: At) -> Result<(), EncodeError> {
        w.u8(VERSION);
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<(), DecodeError> {
        match r.u8() {
            VERSION => Ok(()),
            v => Err(at.out_of_range(v, VERSION_EXPECTED)),
        }
    }
}

/// The enumerations of [`wire_enum!`], as their byte.
pub(super) trait WireEnum: Copy + 'static {
    const ALL: &'static [Self];
    fn from_u8(v: u8) -> Option<Self>;
    fn to_u8(self) -> u8;
    fn name(self) -> &'static str;
}

pub(super) struct Enum<T>(std::marker::PhantomData<T>);
impl<T: WireEnum> Codec for Enum<T> {
    type Value = T;
    const KIND: Option<FieldKind> = Some(FieldKind::U8);
    fn put(v: T, w: &mut Writer, _: At) -> Result<(), EncodeError> {
        w.u8(v.to_u8());
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<T, DecodeError> {
        let v = r.u8();
        T::from_u8(v).ok_or_else(|| at.out_of_range(v, "a defined value"))
    }
    fn values() -> Option<Vec<(u8, &'static str)>> {
        Some(T::ALL.iter().map(|x| (x.to_u8(), x.name())).collect())
    }
}

/// A fault code in 16 bits (room for codes beyond the 32 heartbeat bits).
pub(super) struct FaultCode16;
impl Codec for FaultCode16 {
    type Value = FaultCode;
    const KIND: Option<FieldKind> = Some(FieldKind::U16);
    fn put(v: FaultCode, w: &mut Writer, _: At) -> Result<(), EncodeError> {
        w.u16(v as u16);
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<FaultCode, DecodeError> {
        let code = r.u16();
        u8::try_from(code)
            .ok()
            .and_then(FaultCode::from_u8)
            .ok_or_else(|| at.out_of_range(code, "a defined fault code"))
    }
    fn values() -> Option<Vec<(u8, &'static str)>> {
        Enum::<FaultCode>::values()
    }
}

/// Which axes (bit 0 ascension, bit 1 declination), at least one.
pub(super) struct Axes;
impl Codec for Axes {
    type Value = AxisMask;
    const KIND: Option<FieldKind> = Some(FieldKind::U8);
    fn put(v: AxisMask, w: &mut Writer, _: At) -> Result<(), EncodeError> {
        w.u8(v.bits());
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<AxisMask, DecodeError> {
        let bits = r.u8();
        AxisMask::new(bits).ok_or_else(|| at.out_of_range(bits, "1..=3"))
    }
}

/// A drive frequency, within what the drive takes.
pub(super) struct DriveHz;
impl DriveHz {
    fn check(hz: i32, at: At) -> Result<i32, DecodeError> {
        if hz.unsigned_abs() > DRIVE_LIMIT_HZ as u32 {
            return Err(at.out_of_range(hz, DRIVE_RANGE));
        }
        Ok(hz)
    }
}
impl Codec for DriveHz {
    type Value = i32;
    const KIND: Option<FieldKind> = Some(FieldKind::I32);
    fn put(v: i32, w: &mut Writer, at: At) -> Result<(), EncodeError> {
        w.i32(Self::check(v, at)?);
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<i32, DecodeError> {
        Self::check(r.i32(), at)
    }
}

/// The range of a [`Real`] field.
pub(super) trait RealRange {
    const LO: f32;
    const HI: f32;
    /// `[LO, HI)` rather than `[LO, HI]`.
    const HALF_OPEN: bool = false;
    /// The range as error messages say it.
    const TEXT: &'static str;
}

/// An angle, rate or setpoint as controllers exchange them: finite, |x| ≤ 100000.
pub(super) struct Bounded;
impl RealRange for Bounded {
    const LO: f32 = -SETPOINT_WIRE_LIMIT;
    const HI: f32 = SETPOINT_WIRE_LIMIT;
    const TEXT: &'static str = "finite, |x| ≤ 100000";
}

/// An ICRS right ascension: 0 ≤ ra < 24 h.
pub(super) struct RaHours;
impl RealRange for RaHours {
    const LO: f32 = 0.0;
    const HI: f32 = 24.0;
    const HALF_OPEN: bool = true;
    const TEXT: &'static str = "0 ≤ ra < 24 h";
}

/// An ICRS declination: −90..=90°.
pub(super) struct DecDeg;
impl RealRange for DecDeg {
    const LO: f32 = -90.0;
    const HI: f32 = 90.0;
    const TEXT: &'static str = "-90..=90 deg";
}

/// An altitude for a slew: 0..=90° (the horizon limit is the mount's to enforce).
pub(super) struct AltDeg;
impl RealRange for AltDeg {
    const LO: f32 = 0.0;
    const HI: f32 = 90.0;
    const TEXT: &'static str = "0..=90 deg";
}

/// An azimuth: 0 ≤ az < 360°.
pub(super) struct AzDeg;
impl RealRange for AzDeg {
    const LO: f32 = 0.0;
    const HI: f32 = 360.0;
    const HALF_OPEN: bool = true;
    const TEXT: &'static str = "0 ≤ az < 360 deg";
}

/// A tracking rate in right ascension: |x| ≤ 100″/s.
pub(super) struct RaRate;
impl RealRange for RaRate {
    const LO: f32 = -100.0;
    const HI: f32 = 100.0;
    const TEXT: &'static str = "|x| ≤ 100 arcsec/s";
}

/// An altitude that may be below the horizon (a parked tube, a test pose).
pub(super) struct SignedAltDeg;
impl RealRange for SignedAltDeg {
    const LO: f32 = -90.0;
    const HI: f32 = 90.0;
    const TEXT: &'static str = "-90..=90 deg";
}

/// The microseconds of a second: 0..1000000.
pub(super) struct Micros;
impl Codec for Micros {
    type Value = u32;
    const KIND: Option<FieldKind> = Some(FieldKind::U32);
    fn put(v: u32, w: &mut Writer, at: At) -> Result<(), EncodeError> {
        if v >= 1_000_000 {
            return Err(at.out_of_range(v, "0..1000000 us"));
        }
        w.u32(v);
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<u32, DecodeError> {
        match r.u32() {
            v if v < 1_000_000 => Ok(v),
            v => Err(at.out_of_range(v, "0..1000000 us")),
        }
    }
}

/// An `f32` that must be finite and within its range.
pub(super) struct Real<R>(std::marker::PhantomData<R>);
impl<R: RealRange> Real<R> {
    fn check(v: f32, at: At) -> Result<f32, DecodeError> {
        let below_top = if R::HALF_OPEN { v < R::HI } else { v <= R::HI };
        if !(v.is_finite() && v >= R::LO && below_top) {
            return Err(at.out_of_range(v, R::TEXT));
        }
        Ok(v)
    }
}
impl<R: RealRange> Codec for Real<R> {
    type Value = f32;
    const KIND: Option<FieldKind> = Some(FieldKind::F32);
    fn put(v: f32, w: &mut Writer, at: At) -> Result<(), EncodeError> {
        w.f32(Self::check(v, at)?);
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<f32, DecodeError> {
        Self::check(r.f32(), at)
    }
}

/// A declination tracking rate, ″/s, in hundredths: |x| ≤ 300″/s.
pub(super) struct DecRate;
impl DecRate {
    fn check(v: f32, at: At) -> Result<f32, DecodeError> {
        if !(v.is_finite() && v.abs() <= 300.0) {
            return Err(at.out_of_range(v, "|x| ≤ 300 arcsec/s"));
        }
        Ok(v)
    }
}
impl Codec for DecRate {
    type Value = f32;
    const KIND: Option<FieldKind> = Some(FieldKind::I16);
    fn put(v: f32, w: &mut Writer, at: At) -> Result<(), EncodeError> {
        w.i16((Self::check(v, at)? * 100.0).round() as i16);
        Ok(())
    }
    fn get(r: &mut Reader, at: At) -> Result<f32, DecodeError> {
        Self::check(f32::from(r.i16()) / 100.0, at)
    }
}

/// A non-negative quantity in tenths, saturating at the u16 range (NaN → the maximum).
pub(super) struct Tenths;
impl Codec for Tenths {
    type Value = f32;
    const KIND: Option<FieldKind> = Some(FieldKind::U16);
    fn put(v: f32, w: &mut Writer, _: At) -> Result<(), EncodeError> {
        w.u16(if v.is_nan() {
            u16::MAX
        } else {
            (v * 10.0).round().clamp(0.0, f32::from(u16::MAX)) as u16
        });
        Ok(())
    }
    fn get(r: &mut Reader, _: At) -> Result<f32, DecodeError> {
        Ok(f32::from(r.u16()) / 10.0)
    }
}
