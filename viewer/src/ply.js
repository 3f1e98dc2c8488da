// The binary PLY of GET /v1/scenes/{id}/pointcloud.ply: x y z (float32) red green blue (uint8)
// segment (int32), little-endian, 19 bytes a vertex.

export function parsePly(buffer) {
  const bytes = new Uint8Array(buffer);
  const marker = "end_header\n";
  const head = new TextDecoder().decode(bytes.subarray(0, Math.min(bytes.length, 1024)));
  const headerEnd = head.indexOf(marker);
  if (!head.startsWith("ply") || headerEnd < 0) throw new Error("not a PLY file");
  const count = Number(/element vertex (\d+)/.exec(head)[1]);
  const view = new DataView(buffer, headerEnd + marker.length);
  const positions = new Float32Array(count * 3);
  const colours = new Float32Array(count * 3);
  const segments = new Int32Array(count);
  for (let i = 0, o = 0; i < count; i++, o += 19) {
    positions[3 * i] = view.getFloat32(o, true);
    positions[3 * i + 1] = view.getFloat32(o + 4, true);
    positions[3 * i + 2] = view.getFloat32(o + 8, true);
    colours[3 * i] = view.getUint8(o + 12) / 255;
    colours[3 * i + 1] = view.getUint8(o + 13) / 255;
    colours[3 * i + 2] = view.getUint8(o + 14) / 255;
    segments[i] = view.getInt32(o + 15, true);
  }
  return { count, positions, colours, segments };
}
