"""Screenshot the viewer in headless Chromium (Debian's /usr/bin/chromium, driven by Playwright).

    python scripts/viewer_screenshot.py --server http://127.0.0.1:8000 --scene ID --query red \
        --out docs/viewer-redkitchen.png [--edges] [--by-object]

How docs/viewer-redkitchen.png was made: `ovsg serve --model probe-color`, then
`ovsg upload ../shared/data/7scenes-redkitchen --params '{"stride": 10, "voxel_size": 0.015}' --wait`
(every 10th of the 500 frames), then this script with `--query red`.
"""

from __future__ import annotations

import argparse

from playwright.sync_api import sync_playwright

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--server", default="http://127.0.0.1:8000")
    parser.add_argument("--scene", required=True)
    parser.add_argument("--query", default="")
    parser.add_argument("--out", required=True)
    parser.add_argument("--edges", action="store_true", help="show the relations")
    parser.add_argument("--by-object", action="store_true", help="colour points by object")
    parser.add_argument("--size", default="1600x1000", help="viewport WIDTHxHEIGHT")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": width, "height": height})
        page.goto(f"{args.server}/viewer?scene={args.scene}")
        page.wait_for_selector("body[data-state='ready']", timeout=120_000)
        if args.by_object:
            page.check("input[name=colour][value=segment]")
        if args.edges:
            page.check("#show-edges")
        if args.query:
            page.fill("#query", args.query)
            page.press("#query", "Enter")
            page.wait_for_selector(f"#results[data-query='{args.query}'] li[data-object-id]", timeout=30_000)
            page.wait_for_timeout(1500)  # thumbnails
        page.screenshot(path=args.out)
        browser.close()


if __name__ == "__main__":
    main()
