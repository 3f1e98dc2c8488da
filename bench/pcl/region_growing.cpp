// PCL peer of ovsg's segmentation: NormalEstimationOMP (k nearest) + RegionGrowing (smooth mode).
// Usage: pcl_region_growing CLOUD.pcd LABELS.bin [knn smoothness curvature min_size threads [NORMALS.bin]]
// Prints "points=... normals_seconds=... growing_seconds=... segments=... peak_rss_mb=..."; LABELS.bin is int32 per point
// (cluster number in PCL's output order, -1 = in no cluster); NORMALS.bin, if named, is float32
// nx ny nz curvature per point.
#include <pcl/features/normal_3d_omp.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/segmentation/region_growing.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "peak_rss.h"


int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s CLOUD.pcd LABELS.bin [knn smoothness curvature min_size threads [NORMALS.bin]]\n", argv[0]);
    return 2;
  }
  const int knn = argc > 3 ? std::atoi(argv[3]) : 100;
  const float smoothness = argc > 4 ? std::atof(argv[4]) : 0.05f;
  const float curvature = argc > 5 ? std::atof(argv[5]) : 1.0f;
  const int min_size = argc > 6 ? std::atoi(argv[6]) : 50;
  const int threads = argc > 7 ? std::atoi(argv[7]) : 0;

  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  if (pcl::io::loadPCDFile(argv[1], *cloud) != 0) return 1;

  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  pcl::search::KdTree<pcl::PointXYZ>::Ptr tree(new pcl::search::KdTree<pcl::PointXYZ>);
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  pcl::NormalEstimationOMP<pcl::PointXYZ, pcl::Normal> estimator;
  estimator.setNumberOfThreads(threads);
  estimator.setSearchMethod(tree);
  estimator.setInputCloud(cloud);
  estimator.setKSearch(knn);
  estimator.compute(*normals);
  const auto t1 = Clock::now();

  pcl::RegionGrowing<pcl::PointXYZ, pcl::Normal> growing;
  growing.setMinClusterSize(min_size);
  growing.setMaxClusterSize(std::numeric_limits<int>::max());
  growing.setSearchMethod(tree);
  growing.setNumberOfNeighbours(knn);
  growing.setInputCloud(cloud);
  growing.setInputNormals(normals);
  growing.setSmoothnessThreshold(smoothness);
  growing.setCurvatureThreshold(curvature);
  std::vector<pcl::PointIndices> clusters;
  growing.extract(clusters);
  const auto t2 = Clock::now();

  std::vector<int> labels(cloud->size(), -1);
  for (std::size_t c = 0; c < clusters.size(); ++c)
    for (const auto i : clusters[c].indices) labels[i] = static_cast<int>(c);
  std::ofstream(argv[2], std::ios::binary)
      .write(reinterpret_cast<const char*>(labels.data()), labels.size() * sizeof(int));
  if (argc > 8) {
    std::vector<float> out;
    out.reserve(normals->size() * 4);
    for (const auto& n : normals->points) out.insert(out.end(), {n.normal_x, n.normal_y, n.normal_z, n.curvature});
    std::ofstream(argv[8], std::ios::binary).write(reinterpret_cast<const char*>(out.data()), out.size() * sizeof(float));
  }
  const double normals_s = std::chrono::duration<double>(t1 - t0).count();
  const double growing_s = std::chrono::duration<double>(t2 - t1).count();
  std::printf("points=%zu normals_seconds=%.3f growing_seconds=%.3f segments=%zu peak_rss_mb=%.0f\n", cloud->size(),
              normals_s, growing_s, clusters.size(), peak_rss_mb());
  return 0;
}
