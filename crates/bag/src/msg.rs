//! The ROS 2 messages a bag is read and written for, decoded from and
//! encoded to CDR ([`crate::cdr`]).

use crate::cdr::{CdrReader, CdrResult, CdrWriter};

pub const POINTCLOUD2: &str = "sensor_msgs/msg/PointCloud2";
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";

/// The `ros2msg` schema of `sensor_msgs/msg/PointCloud2`: the type's own
/// definition, then each dependency after a line of 80 `=` and `MSG: NAME`,
/// as rosbag2 and `mcap-ros2-support` write it (what Foxglove and `ros2
/// bag` parse).
pub const POINTCLOUD2_DEFINITION: &str = "\
std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8=1
uint8 UINT8=2
uint8 INT16=3
uint8 UINT16=4
uint8 INT32=5
uint8 UINT32=6
uint8 FLOAT32=7
uint8 FLOAT64=8
string name
uint32 offset
uint8 datatype
uint32 count
";

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn seconds(self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }

    pub fn nanoseconds(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    fn read(r: &mut CdrReader) -> CdrResult<Time> {
        Ok(Time {
            sec: r.i32("stamp.sec")?,
            nanosec: r.u32("stamp.nanosec")?,
        })
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut CdrReader) -> CdrResult<Header> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string("header.frame_id")?,
        })
    }

    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.stamp.sec);
        w.u32(self.stamp.nanosec);
        w.string(&self.frame_id);
    }
}

/// `sensor_msgs/PointField`'s datatype constants.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Datatype {
    Int8 = 1,
    Uint8 = 2,
    Int16 = 3,
    Uint16 = 4,
    Int32 = 5,
    Uint32 = 6,
    Float32 = 7,
    Float64 = 8,
}

impl Datatype {
    pub fn from_code(code: u8) -> Option<Datatype> {
        use Datatype::*;
        Some(match code {
            1 => Int8,
            2 => Uint8,
            3 => Int16,
            4 => Uint16,
            5 => Int32,
            6 => Uint32,
            7 => Float32,
            8 => Float64,
            _ => return None,
        })
    }

    pub fn size(self) -> usize {
        use Datatype::*;
        match self {
            Int8 | Uint8 => 1,
            Int16 | Uint16 => 2,
            Int32 | Uint32 | Float32 => 4,
            Float64 => 8,
        }
    }

    pub fn name(self) -> &'static str {
        use Datatype::*;
        match self {
            Int8 => "INT8",
            Uint8 => "UINT8",
            Int16 => "INT16",
            Uint16 => "UINT16",
            Int32 => "INT32",
            Uint32 => "UINT32",
            Float32 => "FLOAT32",
            Float64 => "FLOAT64",
        }
    }
}

/// `sensor_msgs/PointField`; `datatype` is the raw code (an unknown code is
/// reported when the field is used, not when the message is decoded).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`, its `data` borrowed from the message.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud2<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
    pub is_dense: bool,
}

impl<'a> PointCloud2<'a> {
    pub fn decode(bytes: &'a [u8]) -> CdrResult<PointCloud2<'a>> {
        let mut r = CdrReader::new(bytes)?;
        let header = Header::read(&mut r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        // A field is at least a 4-byte name length, offset, datatype, count.
        let n = r.len("fields", 13)?;
        let mut fields = Vec::with_capacity(n);
        for _ in 0..n {
            fields.push(PointField {
                name: r.string("fields.name")?,
                offset: r.u32("fields.offset")?,
                datatype: r.u8("fields.datatype")?,
                count: r.u32("fields.count")?,
            });
        }
        Ok(PointCloud2 {
            header,
            height,
            width,
            fields,
            is_bigendian: r.bool("is_bigendian")?,
            point_step: r.u32("point_step")?,
            row_step: r.u32("row_step")?,
            data: r.bytes("data")?,
            is_dense: r.bool("is_dense")?,
        })
    }

    pub fn field(&self, name: &str) -> Option<&PointField> {
        self.fields.iter().find(|f| f.name == name)
    }

    pub fn points(&self) -> usize {
        self.height as usize * self.width as usize
    }
}

/// Encodes a PointCloud2 whose `data` the caller writes in place:
/// `fill` gets the `height * row_step` bytes.
pub fn encode_pointcloud2(
    header: &Header,
    height: u32,
    width: u32,
    fields: &[PointField],
    point_step: u32,
    is_dense: bool,
    fill: impl FnOnce(&mut [u8]),
) -> Vec<u8> {
    let row_step = width * point_step;
    let data_len = height as usize * row_step as usize;
    let mut w = CdrWriter::with_capacity(data_len + 256);
    header.write(&mut w);
    w.u32(height);
    w.u32(width);
    w.u32(fields.len() as u32);
    for f in fields {
        w.string(&f.name);
        w.u32(f.offset);
        w.u8(f.datatype);
        w.u32(f.count);
    }
    w.bool(false);
    w.u32(point_step);
    w.u32(row_step);
    fill(w.bytes_in_place(data_len));
    w.bool(is_dense);
    w.finish()
}

/// `geometry_msgs/TransformStamped`: `parent_from_child` at `stamp`, the
/// parent being `header.frame_id`.
#[derive(Clone, Debug, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub translation: [f64; 3],
    /// x, y, z, w.
    pub rotation: [f64; 4],
}

/// Decodes `tf2_msgs/msg/TFMessage`.
pub fn decode_tf_message(bytes: &[u8]) -> CdrResult<Vec<TransformStamped>> {
    let mut r = CdrReader::new(bytes)?;
    // Header (8) + two strings (8) + 7 float64 (56).
    let n = r.len("transforms", 72)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let header = Header::read(&mut r)?;
        let child_frame_id = r.string("child_frame_id")?;
        let mut t = [0.0; 3];
        for v in &mut t {
            *v = r.f64("translation")?;
        }
        let mut q = [0.0; 4];
        for v in &mut q {
            *v = r.f64("rotation")?;
        }
        out.push(TransformStamped {
            header,
            child_frame_id,
            translation: t,
            rotation: q,
        });
    }
    Ok(out)
}

/// Encodes `tf2_msgs/msg/TFMessage` (tests and tools write /tf with it).
pub fn encode_tf_message(transforms: &[TransformStamped]) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(96 * transforms.len());
    w.u32(transforms.len() as u32);
    for t in transforms {
        t.header.write(&mut w);
        w.string(&t.child_frame_id);
        for v in t.translation {
            w.f64(v);
        }
        for v in t.rotation {
            w.f64(v);
        }
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tf_round_trip() {
        let t = TransformStamped {
            header: Header {
                stamp: Time { sec: 3, nanosec: 7 },
                frame_id: "map".into(),
            },
            child_frame_id: "velodyne".into(),
            translation: [1.0, 2.0, 3.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
        };
        let bytes = encode_tf_message(std::slice::from_ref(&t));
        assert_eq!(decode_tf_message(&bytes).unwrap(), vec![t]);
        // Cut anywhere: an error, never a panic.
        for n in 0..bytes.len() {
            assert!(decode_tf_message(&bytes[..n]).is_err(), "cut at {n}");
        }
    }

    #[test]
    fn cloud_round_trip_and_cuts() {
        let header = Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "velo".into(),
        };
        let fields = [PointField {
            name: "x".into(),
            offset: 0,
            datatype: 7,
            count: 1,
        }];
        let bytes = encode_pointcloud2(&header, 1, 3, &fields, 4, true, |d| {
            d.copy_from_slice(&[1u8; 12]);
        });
        let c = PointCloud2::decode(&bytes).unwrap();
        assert_eq!(c.header, header);
        assert_eq!(c.data, &[1u8; 12]);
        assert_eq!(c.row_step, 12);
        assert!(c.is_dense);
        for n in 0..bytes.len() {
            assert!(PointCloud2::decode(&bytes[..n]).is_err(), "cut at {n}");
        }
    }
}
