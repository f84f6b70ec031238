//! A bag's records streamed in file order with the `mcap` crate's sans-io
//! linear reader: the file is read in small pieces and chunks are
//! decompressed one at a time, so memory stays bounded by a chunk and a
//! message whatever the bag's size. The summary at the end is not needed
//! (and a truncated file has none).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use mcap::records::{Metadata, Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader};

use crate::{BagError, Result};

/// A schema as it is in the bag.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SchemaRecord {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A channel (topic) as it is in the bag.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelRecord {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// A message, its bytes owned.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MessageRecord {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// An attachment, its bytes owned.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AttachmentRecord {
    pub log_time: u64,
    pub create_time: u64,
    pub name: String,
    pub media_type: String,
    pub data: Vec<u8>,
}

/// The records of the data section that a copy of the bag keeps.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BagRecord {
    Schema(SchemaRecord),
    Channel(ChannelRecord),
    Message(MessageRecord),
    Metadata(Metadata),
    Attachment(AttachmentRecord),
}

/// Streams a bag's records. Iteration ends at the data end record; a file
/// that ends before it yields every complete record and then
/// [`BagError::Truncated`].
pub struct BagReader {
    path: PathBuf,
    file: File,
    reader: LinearReader,
    messages: u64,
    done: bool,
    schemas: HashMap<u16, SchemaRecord>,
    channels: HashMap<u16, ChannelRecord>,
}

impl BagReader {
    pub fn open(path: &Path) -> Result<BagReader> {
        let file = File::open(path).map_err(|e| BagError::io(path, e))?;
        Ok(BagReader {
            path: path.to_path_buf(),
            file,
            reader: LinearReader::new(),
            messages: 0,
            done: false,
            schemas: HashMap::new(),
            channels: HashMap::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every channel seen so far.
    pub fn channels(&self) -> &HashMap<u16, ChannelRecord> {
        &self.channels
    }

    /// The channel of `id` and its schema's name ("" without a schema).
    pub fn channel(&self, id: u16) -> Option<(&ChannelRecord, &str)> {
        let c = self.channels.get(&id)?;
        let schema = self
            .schemas
            .get(&c.schema_id)
            .map_or("", |s| s.name.as_str());
        Some((c, schema))
    }

    fn mcap_error(&self, err: mcap::McapError) -> BagError {
        match err {
            mcap::McapError::UnexpectedEof => BagError::Truncated {
                path: self.path.clone(),
                messages: self.messages,
            },
            err => BagError::Mcap {
                path: self.path.clone(),
                err,
            },
        }
    }

    fn next_record(&mut self) -> Option<Result<BagRecord>> {
        loop {
            let event = match self.reader.next_event()? {
                Ok(e) => e,
                Err(e) => return Some(Err(self.mcap_error(e))),
            };
            let (opcode, data) = match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = self.reader.insert(need);
                    let n = loop {
                        match self.file.read(buf) {
                            Ok(n) => break n,
                            // Interrupted: read again.
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => return Some(Err(BagError::io(&self.path, e))),
                        }
                    };
                    self.reader.notify_read(n);
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => (opcode, data),
            };
            if opcode == op::DATA_END {
                // The summary after it repeats what was read.
                return None;
            }
            let record = match mcap::parse_record(opcode, data) {
                Ok(r) => r,
                Err(e) => {
                    let path = self.path.clone();
                    return Some(Err(BagError::Mcap { path, err: e }));
                }
            };
            let out = match record {
                Record::Schema { header, data } => BagRecord::Schema(SchemaRecord {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned(),
                }),
                Record::Channel(c) => BagRecord::Channel(ChannelRecord {
                    id: c.id,
                    schema_id: c.schema_id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    metadata: c.metadata,
                }),
                Record::Message { header, data } => BagRecord::Message(MessageRecord {
                    channel_id: header.channel_id,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                }),
                Record::Metadata(m) => BagRecord::Metadata(m),
                Record::Attachment { header, data, .. } => {
                    BagRecord::Attachment(AttachmentRecord {
                        log_time: header.log_time,
                        create_time: header.create_time,
                        name: header.name,
                        media_type: header.media_type,
                        data: data.into_owned(),
                    })
                }
                _ => continue,
            };
            match &out {
                BagRecord::Schema(s) => {
                    self.schemas.insert(s.id, s.clone());
                }
                BagRecord::Channel(c) => {
                    self.channels.insert(c.id, c.clone());
                }
                BagRecord::Message(_) => self.messages += 1,
                _ => {}
            }
            return Some(Ok(out));
        }
    }
}

impl Iterator for BagReader {
    type Item = Result<BagRecord>;

    fn next(&mut self) -> Option<Result<BagRecord>> {
        if self.done {
            return None;
        }
        let item = self.next_record();
        if !matches!(item, Some(Ok(_))) {
            self.done = true;
        }
        item
    }
}
