// @ts-check
/**
 * The scan's facts in the side panel: points, the scanner position it was projected from with
 * its provenance (file, given, estimated + the estimate's score), and how many points fell off
 * the project's grid — a warning above 1 %, since those points get no label from the masks.
 */

import { h } from "../dom.js";

export const OFF_GRID_WARN = 0.01;

/** @param {number} v */
const num = (v) => v.toLocaleString("en-US");

/** @param {import("../api.js").Scan} scan @returns {HTMLElement} */
export function scanInfo(scan) {
  const ingest = (scan.stats && scan.stats.ingest) || {};
  const rows = [];
  if (ingest.points !== undefined) rows.push(["Points", num(ingest.points)]);
  if (ingest.valid_pixels !== undefined) rows.push(["Pixels with a point", num(ingest.valid_pixels)]);
  if (scan.scanner_position) {
    rows.push(["Scanner at", scan.scanner_position.map((v) => v.toFixed(3)).join(", ")]);
  }
  if (scan.pose_provenance) {
    const score = scan.pose_score === null || scan.pose_score === undefined ? "" : ` (score ${scan.pose_score.toFixed(3)})`;
    rows.push(["Pose", `${scan.pose_provenance}${score}`]);
  }
  const box = h("section", { class: "panel-box", id: "scan-info" }, h("h3", {}, "Scan"),
    h("dl", { class: "readout" }, ...rows.flatMap(([k, v]) => [h("dt", {}, k), h("dd", {}, v)])));
  const off = scan.off_grid_points;
  if (off !== null && off !== undefined) {
    const frac = scan.off_grid_fraction || 0;
    const text = `${num(off)} points off the grid (${(100 * frac).toFixed(1)} %)`;
    box.append(h("p", { id: "off-grid", class: frac > OFF_GRID_WARN ? "warn small" : "muted small",
      title: "Points outside the project's zenith range, at the scanner or not finite: no mask pixel labels them" },
    frac > OFF_GRID_WARN ? `⚠ ${text}` : text));
  }
  return box;
}
