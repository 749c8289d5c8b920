"""``novelmap report --html``: one self-contained report.html, checked in headless Chromium."""

from __future__ import annotations

import re

from test_report import REGISTRY, matrix_dir  # noqa: F401 (the fixture)
from test_serve_live_page import browser  # noqa: F401 (the fixture; skips without Chromium)

from novelmap.experiments.report import write_report
from novelmap.experiments.report_html import markdown_to_html


def test_markdown_of_the_report_becomes_html(tmp_path):
    (tmp_path / "a.png").write_bytes(b"\x89PNG\r\n\x1a\nxx")
    page = markdown_to_html(
        "# Title <x>\n\nSome `code` and **bold**\ntext.\n\n![alt](a.png)\n\n"
        "| method | n |\n|---|---|\n| planner=ipp | 3 |\n\n* **AUC**: the area\n  under the curve\n",
        tmp_path,
        "t",
    )
    assert "<h1>Title &lt;x&gt;</h1>" in page
    assert "<p>Some <code>code</code> and <strong>bold</strong> text.</p>" in page
    assert '<img alt="alt" src="data:image/png;base64,iVBORw0KGgp4eA==">' in page
    assert "<tr><th>method</th><th>n</th></tr>\n<tr><td>planner=ipp</td><td>3</td></tr>" in page
    assert "<ul><li><strong>AUC</strong>: the area under the curve</li></ul>" in page


def test_report_html_is_one_file_that_a_browser_shows_whole(
    matrix_dir,  # noqa: F811
    browser,  # noqa: F811
    tmp_path,
):
    report = write_report(matrix_dir, mission=3, out=tmp_path / "r", registry=REGISTRY, html=True)
    page_file = report.with_name("report.html")
    text = page_file.read_text()
    # Self-contained: every image inline, no link to any other file or host.
    assert re.findall(r'(?:src|href)="(?!data:)', text) == []
    outside = re.sub(r'"data:[^"]*"', '""', text)
    assert "http:" not in outside and "https:" not in outside and "url(" not in outside
    page = browser.new_page()
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    page.goto(page_file.as_uri())
    page.wait_for_load_state("load")
    sizes = page.eval_on_selector_all("img", "imgs => imgs.map(i => [i.complete, i.naturalWidth])")
    assert len(sizes) == 3 and all(done and width > 100 for done, width in sizes), sizes
    assert page.eval_on_selector_all("table", "t => t.length") >= 3
    assert "| planner=oracle | 2 |" not in page.inner_text("body")  # tables, not Markdown
    assert page.text_content("h1") == f"Report on {matrix_dir}"
    assert all(url.startswith(("file:", "data:")) for url in requests), requests
    page.close()
