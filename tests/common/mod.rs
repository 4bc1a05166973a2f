//! Helpers shared by the MCAP tests.

/// The Python-written fixture recording.
pub fn fixture_bytes() -> Vec<u8> {
    std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ros2_small.mcap"
    ))
    .unwrap()
}

/// The same messages re-written with other container options (no CRCs; `chunked` picks uncompressed
/// chunks or messages outside chunks without any summary or index).
pub fn rewrite(bytes: &[u8], chunked: bool) -> Vec<u8> {
    let options = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(None)
        .use_chunks(chunked)
        .chunk_size(Some(8 << 10))
        .emit_summary_records(chunked)
        .emit_message_indexes(chunked)
        .emit_summary_offsets(chunked)
        .calculate_chunk_crcs(false)
        .calculate_data_section_crc(false)
        .calculate_summary_section_crc(false);
    let mut w = options.create(std::io::Cursor::new(Vec::new())).unwrap();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        w.write(&m.unwrap()).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}
