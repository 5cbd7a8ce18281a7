// Preamble of the tiltalloc report. reports/report.py appends the title page, the outline
// and one block per page; nothing in here depends on the numbers of a run.
#let report-setup(title: "", date: none, body) = {
  set document(title: title, author: "tiltalloc", date: date)
  set page(paper: "a4", margin: (x: 1.6cm, y: 1.5cm),
           numbering: "1", number-align: right)
  set text(font: "Libertinus Serif", size: 10pt, lang: "en")
  set par(justify: true)
  set heading(numbering: "1.1")
  show heading.where(level: 1): it => { set text(size: 14pt); it; v(0.3em) }
  show heading.where(level: 2): it => { set text(size: 11.5pt); it; v(0.15em) }
  show figure.caption: set text(size: 8.5pt)
  show figure.where(kind: table): set figure.caption(position: top)
  // a long table (Table 1) may go on over the next sheet, its header repeated; the others
  // stay whole, their caption (on top) with their rows
  show <scenarios>: set block(breakable: true)
  show raw: set text(font: "DejaVu Sans Mono", size: 7.5pt)
  body
}

// A page in landscape A4 (figures with many columns of panels).
#let landscape(body) = page(paper: "a4", flipped: true, margin: (x: 1.2cm, y: 1.0cm), body)

// A small grey note under a figure or table.
#let note(body) = block(above: 0.6em, text(size: 8pt, fill: luma(35%), body))
