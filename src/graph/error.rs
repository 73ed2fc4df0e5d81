//! Graph diagnostics: one or several, each with the file, a labelled span and
//! an optional hint, rendered by miette.

use std::fmt;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;

use iceg_nodes::value::Span;
use miette::{GraphicalReportHandler, GraphicalTheme, LabeledSpan, NamedSource, SourceCode};

use super::source::SourceFile;

#[derive(Debug, Clone)]
struct Label {
    span: Span,
    text: String,
    primary: bool,
}

/// One problem in a graph.
#[derive(Debug, Clone)]
pub struct Diagnostic {
    pub message: String,
    pub help: Option<String>,
    file: Option<Arc<SourceFile>>,
    labels: Vec<Label>,
    /// miette's source, named `path:line:col` (column in characters, which miette would count in bytes).
    named: Option<NamedSource<Arc<str>>>,
}

impl Diagnostic {
    /// A problem that belongs to no file (for example a `--set` key).
    pub fn new(message: impl Into<String>) -> Diagnostic {
        Diagnostic { message: message.into(), help: None, file: None, labels: Vec::new(), named: None }
    }

    /// A problem at `span` of `file`, the span labelled `label`.
    pub fn at(file: &Arc<SourceFile>, span: Span, label: impl Into<String>, message: impl Into<String>) -> Diagnostic {
        let (line, col) = file.line_col(span.start);
        let name = format!("{}:{line}:{col}", file.path.display());
        Diagnostic {
            message: message.into(),
            help: None,
            file: Some(file.clone()),
            labels: vec![Label { span, text: label.into(), primary: true }],
            named: Some(NamedSource::new(name, file.text.clone())),
        }
    }

    /// A secondary label in the same file.
    pub fn with_label(mut self, span: Span, text: impl Into<String>) -> Diagnostic {
        self.labels.push(Label { span, text: text.into(), primary: false });
        self
    }

    pub fn with_help(mut self, help: impl Into<String>) -> Diagnostic {
        self.help = Some(help.into());
        self
    }

    pub fn with_help_opt(self, help: Option<String>) -> Diagnostic {
        match help {
            Some(h) => self.with_help(h),
            None => self,
        }
    }

    /// File, 1-based line and column (in characters) of the primary label.
    pub fn location(&self) -> Option<(PathBuf, usize, usize)> {
        let file = self.file.as_ref()?;
        let (line, col) = file.line_col(self.labels.first()?.span.start);
        Some((file.path.clone(), line, col))
    }

    /// Identity for de-duplication: the same problem reached twice (a subgraph file
    /// included by two nodes) is reported once.
    fn key(&self) -> (Option<PathBuf>, usize, usize, &str) {
        let (start, end) = self.labels.first().map_or((0, 0), |l| (l.span.start, l.span.end));
        (self.file.as_ref().map(|f| f.path.clone()), start, end, &self.message)
    }
}

impl Diagnostic {
    /// One line: `path:line:col: message`.
    pub fn line(&self) -> String {
        match self.location() {
            Some((path, line, col)) => format!("{}:{line}:{col}: {}", path.display(), self.message),
            None => self.message.clone(),
        }
    }
}

/// The message alone: miette prints the location itself.
impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Diagnostic {}

impl miette::Diagnostic for Diagnostic {
    fn help<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        self.help.as_ref().map(|h| Box::new(h) as Box<dyn fmt::Display>)
    }
    fn source_code(&self) -> Option<&dyn SourceCode> {
        self.named.as_ref().map(|n| n as &dyn SourceCode)
    }
    fn labels(&self) -> Option<Box<dyn Iterator<Item = LabeledSpan> + '_>> {
        self.named.as_ref()?;
        let len = self.file.as_ref().map_or(0, |f| f.text.len());
        Some(Box::new(self.labels.iter().map(move |l| {
            let start = l.span.start.min(len);
            let span = (start, l.span.end.clamp(start, len) - start);
            let text = (!l.text.is_empty()).then(|| l.text.clone());
            if l.primary {
                LabeledSpan::new_primary_with_span(text, span)
            } else {
                LabeledSpan::new_with_span(text, span)
            }
        })))
    }
}

/// Why a graph did not load: one or several diagnostics.
#[derive(Debug, Clone)]
pub struct GraphError {
    diagnostics: Vec<Diagnostic>,
    files: Vec<PathBuf>,
}

impl GraphError {
    /// Keeps the first of diagnostics that are the same problem at the same place.
    pub fn new(diagnostics: Vec<Diagnostic>) -> GraphError {
        let mut seen = std::collections::HashSet::new();
        let mut unique = Vec::with_capacity(diagnostics.len());
        for d in diagnostics {
            let key = d.key();
            let key = (key.0, key.1, key.2, key.3.to_string());
            if seen.insert(key) {
                unique.push(d);
            }
        }
        GraphError { diagnostics: unique, files: Vec::new() }
    }

    pub fn with_files(mut self, files: Vec<PathBuf>) -> GraphError {
        self.files = files;
        self
    }

    pub fn diagnostics(&self) -> &[Diagnostic] {
        &self.diagnostics
    }

    /// The graph files read before the problems were found (so `watch` can wait
    /// for a fix even when the graph never loaded).
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// miette's graphical report of every diagnostic; colours only on a terminal.
    pub fn render(&self) -> String {
        self.render_with(std::io::stderr().is_terminal())
    }

    pub fn render_with(&self, colour: bool) -> String {
        let theme = if colour { GraphicalTheme::unicode() } else { GraphicalTheme::unicode_nocolor() };
        let handler = GraphicalReportHandler::new_themed(theme)
            .with_wrap_lines(false)
            .without_primary_span_start()
            .with_links(false);
        let mut out = String::new();
        for d in &self.diagnostics {
            if handler.render_report(&mut out, d).is_err() {
                // miette refused (a span it cannot read): fall back to the plain line.
                out.push_str(&format!("error: {}\n", d.line()));
            }
            out.push('\n');
        }
        let n = self.diagnostics.len();
        if n > 1 {
            out.push_str(&format!("{n} errors\n"));
        }
        out
    }
}

impl fmt::Display for GraphError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, d) in self.diagnostics.iter().enumerate() {
            if i > 0 {
                f.write_str("\n")?;
            }
            f.write_str(&d.line())?;
        }
        Ok(())
    }
}

impl std::error::Error for GraphError {}

impl miette::Diagnostic for GraphError {
    fn help<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        self.diagnostics.first()?.help.as_ref().map(|h| Box::new(h) as Box<dyn fmt::Display>)
    }
    fn source_code(&self) -> Option<&dyn SourceCode> {
        miette::Diagnostic::source_code(self.diagnostics.first()?)
    }
    fn labels(&self) -> Option<Box<dyn Iterator<Item = LabeledSpan> + '_>> {
        miette::Diagnostic::labels(self.diagnostics.first()?)
    }
    fn related<'a>(&'a self) -> Option<Box<dyn Iterator<Item = &'a dyn miette::Diagnostic> + 'a>> {
        Some(Box::new(self.diagnostics.iter().skip(1).map(|d| d as &dyn miette::Diagnostic)))
    }
}
