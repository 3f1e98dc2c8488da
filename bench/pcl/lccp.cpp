// PCL peer of ovsg's "convex" segmenter: SupervoxelClustering + LCCPSegmentation (Stein et al. CVPR
// 2014), set up as PCL's examples/segmentation/example_lccp_segmentation.cpp does.
// Usage: pcl_lccp CLOUD.pcd LABELS.bin voxel seed [knn concavity_deg smoothness min_segment_size threads extended sanity]
// Defaults after voxel and seed are the example's: concavity tolerance 10 deg, smoothness check on at
// 0.1, no small-segment merging; colour importance 0, spatial 1, normal 4; no single-camera
// transform (the cloud is fused from many views) and no supervoxel refinement.
// Normals: PCL's supervoxels compute their own and flip them towards the origin, which only suits a
// single camera's cloud (the example says so). A fused cloud's PCD carries, as its normal fields,
// the direction each point was seen from (FusedCloud.view_dirs); with knn > 0 (default 60, as
// ovsg's convex segmenter) the program estimates k-NN normals (NormalEstimationOMP), flips each
// towards its view direction and gives them to the supervoxels (the information ovsg's segmenter
// has). knn 0: the example's own normals.
// Prints "points=... supervoxels=... normals_seconds=... supervoxel_seconds=... lccp_seconds=... seconds=... segments=...
// peak_rss_mb=..."; LABELS.bin is int32 per point (LCCP segment label, -1 = in no supervoxel).
#include <pcl/features/normal_3d_omp.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <pcl/segmentation/lccp_segmentation.h>
#include <pcl/search/kdtree.h>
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

#include "peak_rss.h"

using PointT = pcl::PointXYZRGBA;


int main(int argc, char** argv) {
  if (argc < 5) {
    std::fprintf(stderr,
                 "usage: %s CLOUD.pcd LABELS.bin voxel seed [knn concavity_deg smoothness min_segment_size threads extended sanity]\n",
                 argv[0]);
    return 2;
  }
  const float voxel = std::atof(argv[3]);
  const float seed = std::atof(argv[4]);
  const int knn = argc > 5 ? std::atoi(argv[5]) : 60;
  const float concavity = argc > 6 ? std::atof(argv[6]) : 10.0f;
  const float smoothness = argc > 7 ? std::atof(argv[7]) : 0.1f;
  const unsigned min_segment_size = argc > 8 ? std::atoi(argv[8]) : 0;
  const int threads = argc > 9 ? std::atoi(argv[9]) : 0;
  const bool extended = argc > 10 && std::atoi(argv[10]) != 0;  // the example's -ec (k factor 1)
  const bool sanity = argc > 11 && std::atoi(argv[11]) != 0;    // the example's -sc

  pcl::PointCloud<pcl::PointNormal> input;  // normal fields: the view directions
  if (pcl::io::loadPCDFile(argv[1], input) != 0) return 1;
  pcl::PointCloud<PointT>::Ptr cloud(new pcl::PointCloud<PointT>);
  cloud->resize(input.size());
  for (std::size_t i = 0; i < input.size(); ++i) {
    (*cloud)[i].x = input[i].x;
    (*cloud)[i].y = input[i].y;
    (*cloud)[i].z = input[i].z;
    (*cloud)[i].rgba = 0;
  }

  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  pcl::SupervoxelClustering<PointT> super(voxel, seed);
  if (knn > 0) {
    pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
    pcl::NormalEstimationOMP<PointT, pcl::Normal> estimator;
    estimator.setNumberOfThreads(threads);
    estimator.setSearchMethod(pcl::search::KdTree<PointT>::Ptr(new pcl::search::KdTree<PointT>));
    estimator.setInputCloud(cloud);
    estimator.setKSearch(knn);
    estimator.compute(*normals);
    for (std::size_t i = 0; i < normals->size(); ++i) {
      auto& n = (*normals)[i];
      const auto& view = input[i];
      if (n.normal_x * view.normal_x + n.normal_y * view.normal_y + n.normal_z * view.normal_z < 0) {
        n.normal_x = -n.normal_x;
        n.normal_y = -n.normal_y;
        n.normal_z = -n.normal_z;
      }
    }
    super.setNormalCloud(normals);
  }
  const auto t_normals = Clock::now();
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
  lccp.setSanityCheck(sanity);
  lccp.setSmoothnessCheck(true, voxel, seed, smoothness);
  lccp.setKFactor(extended ? 1 : 0);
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
  const double normals_s = std::chrono::duration<double>(t_normals - t0).count();
  const double supervoxel_s = std::chrono::duration<double>(t1 - t_normals).count();
  const double lccp_s = std::chrono::duration<double>(t2 - t1).count();
  std::printf(
      "points=%zu supervoxels=%zu normals_seconds=%.3f supervoxel_seconds=%.3f lccp_seconds=%.3f seconds=%.3f segments=%zu "
      "peak_rss_mb=%.0f\n",
      cloud->size(), supervoxels.size(), normals_s, supervoxel_s, lccp_s, normals_s + supervoxel_s + lccp_s, segments.size(),
      peak_rss_mb());
  return labelled->size() == cloud->size() ? 0 : 3;
}
