// PCL peer of ovsg's "convex" segmenter: SupervoxelClustering + LCCPSegmentation (Stein et al. CVPR
// 2014), set up as PCL's examples/segmentation/example_lccp_segmentation.cpp does.
// Usage: pcl_lccp CLOUD.pcd LABELS.bin voxel seed [concavity_deg smoothness min_segment_size vx vy vz]
// Defaults after voxel and seed are the example's: concavity tolerance 10 deg, smoothness check on at
// 0.1, no small-segment merging; colour importance 0, spatial 1, normal 4; no single-camera
// transform (the cloud is fused from many views) and no supervoxel refinement.
// vx vy vz: the point supervoxel normals are flipped towards (PCL flips them towards the origin):
// the cloud is moved by -v before clustering, so a fused room can be oriented from inside.
// Prints "points=... supervoxels=... supervoxel_seconds=... lccp_seconds=... seconds=... segments=...
// peak_rss_mb=..."; LABELS.bin is int32 per point (LCCP segment label, -1 = in no supervoxel).
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <pcl/segmentation/lccp_segmentation.h>
#include <pcl/segmentation/supervoxel_clustering.h>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <set>
#include <string>
#include <vector>

using PointT = pcl::PointXYZRGBA;

// Peak resident set of this process image in MB (VmHWM; ru_maxrss would include a forking parent).
static double peak_rss_mb() {
  std::ifstream status("/proc/self/status");
  for (std::string line; std::getline(status, line);)
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  return -1.0;
}

int main(int argc, char** argv) {
  if (argc < 5) {
    std::fprintf(stderr,
                 "usage: %s CLOUD.pcd LABELS.bin voxel seed [concavity_deg smoothness min_segment_size vx vy vz]\n",
                 argv[0]);
    return 2;
  }
  const float voxel = std::atof(argv[3]);
  const float seed = std::atof(argv[4]);
  const float concavity = argc > 5 ? std::atof(argv[5]) : 10.0f;
  const float smoothness = argc > 6 ? std::atof(argv[6]) : 0.1f;
  const unsigned min_segment_size = argc > 7 ? std::atoi(argv[7]) : 0;
  const float vx = argc > 10 ? std::atof(argv[8]) : 0.0f;
  const float vy = argc > 10 ? std::atof(argv[9]) : 0.0f;
  const float vz = argc > 10 ? std::atof(argv[10]) : 0.0f;

  pcl::PointCloud<pcl::PointXYZ> xyz;
  if (pcl::io::loadPCDFile(argv[1], xyz) != 0) return 1;
  pcl::PointCloud<PointT>::Ptr cloud(new pcl::PointCloud<PointT>);
  cloud->resize(xyz.size());
  for (std::size_t i = 0; i < xyz.size(); ++i) {
    (*cloud)[i].x = xyz[i].x - vx;
    (*cloud)[i].y = xyz[i].y - vy;
    (*cloud)[i].z = xyz[i].z - vz;
    (*cloud)[i].rgba = 0;
  }

  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  pcl::SupervoxelClustering<PointT> super(voxel, seed);
  super.setUseSingleCameraTransform(false);
  super.setInputCloud(cloud);
  super.setColorImportance(0.0f);
  super.setSpatialImportance(1.0f);
  super.setNormalImportance(4.0f);
  std::map<std::uint32_t, pcl::Supervoxel<PointT>::Ptr> supervoxels;
  super.extract(supervoxels);
  std::multimap<std::uint32_t, std::uint32_t> adjacency;
  super.getSupervoxelAdjacency(adjacency);
  const auto t1 = Clock::now();

  pcl::LCCPSegmentation<PointT> lccp;
  lccp.setConcavityToleranceThreshold(concavity);
  lccp.setSanityCheck(false);
  lccp.setSmoothnessCheck(true, voxel, seed, smoothness);
  lccp.setKFactor(0);
  lccp.setInputSupervoxels(supervoxels, adjacency);
  lccp.setMinSegmentSize(min_segment_size);
  lccp.segment();
  pcl::PointCloud<pcl::PointXYZL>::Ptr labelled = super.getLabeledCloud();
  lccp.relabelCloud(*labelled);
  const auto t2 = Clock::now();

  std::vector<int> labels(cloud->size(), -1);
  std::set<std::uint32_t> segments;
  for (std::size_t i = 0; i < labelled->size() && i < labels.size(); ++i) {
    const std::uint32_t label = (*labelled)[i].label;
    if (label == 0) continue;  // in no supervoxel
    labels[i] = static_cast<int>(label);
    segments.insert(label);
  }
  std::ofstream(argv[2], std::ios::binary)
      .write(reinterpret_cast<const char*>(labels.data()), labels.size() * sizeof(int));
  const double supervoxel_s = std::chrono::duration<double>(t1 - t0).count();
  const double lccp_s = std::chrono::duration<double>(t2 - t1).count();
  std::printf(
      "points=%zu supervoxels=%zu supervoxel_seconds=%.3f lccp_seconds=%.3f seconds=%.3f segments=%zu "
      "peak_rss_mb=%.0f\n",
      cloud->size(), supervoxels.size(), supervoxel_s, lccp_s, supervoxel_s + lccp_s, segments.size(),
      peak_rss_mb());
  return labelled->size() == cloud->size() ? 0 : 3;
}
