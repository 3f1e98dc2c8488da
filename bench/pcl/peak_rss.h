// Shared by the PCL peer programs: each reports its own peak memory the same way.
#pragma once

#include <fstream>
#include <string>

// Peak resident set of this process image in MB (VmHWM; ru_maxrss would include a forking parent).
static double peak_rss_mb() {
  std::ifstream status("/proc/self/status");
  for (std::string line; std::getline(status, line);)
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  return -1.0;
}
