//! Letters and finite words over sets of propositions.

use std::collections::BTreeSet;
use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// A set of proposition names: one position of a word, by name.
pub type PropSet = BTreeSet<String>;

/// A letter of one automaton: bit `i` set means the automaton's `i`-th proposition holds.
/// Holds up to 64 propositions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct Letter(u64);

impl Letter {
    /// The letter in which no proposition holds.
    pub const EMPTY: Letter = Letter(0);

    /// The letter with exactly the given bits.
    pub fn from_bits(bits: u64) -> Self {
        Letter(bits)
    }

    /// The letter in which exactly the propositions with these indices (each < 64) hold;
    /// larger indices are ignored.
    pub fn from_indices(indices: impl IntoIterator<Item = usize>) -> Self {
        indices
            .into_iter()
            .fold(Letter::EMPTY, |letter, index| letter.with(index))
    }

    /// The raw bits.
    pub fn bits(self) -> u64 {
        self.0
    }

    /// Whether proposition `index` holds (false for indices ≥ 64).
    pub fn contains(self, index: usize) -> bool {
        index < 64 && self.0 & (1 << index) != 0
    }

    /// This letter with proposition `index` added (unchanged for indices ≥ 64).
    pub fn with(self, index: usize) -> Self {
        if index < 64 {
            Letter(self.0 | 1 << index)
        } else {
            self
        }
    }

    /// Both letters' propositions.
    pub fn union(self, other: Letter) -> Self {
        Letter(self.0 | other.0)
    }

    /// How many propositions hold.
    pub fn len(self) -> usize {
        self.0.count_ones() as usize
    }

    /// Whether no proposition holds.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// Indices of the propositions that hold, ascending.
    pub fn indices(self) -> impl Iterator<Item = usize> {
        (0..64).filter(move |&index| self.contains(index))
    }
}

/// A malformed word; `Display` is one line naming the column.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("column {column}: {message}")]
pub struct WordError {
    column: usize,
    message: String,
}

impl WordError {
    /// The 1-based column of the problem.
    pub fn column(&self) -> usize {
        self.column
    }
}

/// A finite word: a sequence of sets of propositions, written `{a}{b,c}{}`.
///
/// Propositions a formula does not mention are ignored by that formula's automaton, so one word
/// can be checked against several tasks.
#[derive(Debug, Clone, PartialEq, Eq, Default, Hash)]
pub struct Word {
    letters: Vec<PropSet>,
}

impl Word {
    /// The word with these letters.
    pub fn new(letters: Vec<PropSet>) -> Self {
        Word { letters }
    }

    /// Parses `{a}{b,c}{}` (the empty string is the empty word; whitespace is allowed between
    /// all tokens).
    pub fn parse(src: &str) -> Result<Self, WordError> {
        WordParser::new(src).word()
    }

    /// The letters in order.
    pub fn letters(&self) -> &[PropSet] {
        &self.letters
    }

    /// Appends a letter.
    pub fn push(&mut self, letter: PropSet) {
        self.letters.push(letter);
    }

    /// Number of letters.
    pub fn len(&self) -> usize {
        self.letters.len()
    }

    /// Whether the word has no letters.
    pub fn is_empty(&self) -> bool {
        self.letters.is_empty()
    }
}

impl FromStr for Word {
    type Err = WordError;

    fn from_str(src: &str) -> Result<Self, WordError> {
        Word::parse(src)
    }
}

impl fmt::Display for Word {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for letter in &self.letters {
            f.write_str("{")?;
            for (i, prop) in letter.iter().enumerate() {
                if i > 0 {
                    f.write_str(",")?;
                }
                f.write_str(prop)?;
            }
            f.write_str("}")?;
        }
        Ok(())
    }
}

/// Character cursor over a word's text.
struct WordParser<'a> {
    chars: std::iter::Peekable<std::str::Chars<'a>>,
    column: usize,
}

impl<'a> WordParser<'a> {
    fn new(src: &'a str) -> Self {
        WordParser {
            chars: src.chars().peekable(),
            column: 1,
        }
    }

    fn error(&self, message: impl Into<String>) -> WordError {
        WordError {
            column: self.column,
            message: message.into(),
        }
    }

    fn bump(&mut self) -> Option<char> {
        let c = self.chars.next()?;
        self.column += 1;
        Some(c)
    }

    fn skip_whitespace(&mut self) -> Option<char> {
        while self.chars.peek().is_some_and(|c| c.is_whitespace()) {
            self.bump();
        }
        self.chars.peek().copied()
    }

    fn found(c: Option<char>) -> String {
        match c {
            Some(c) => format!("'{c}'"),
            None => "end of input".to_owned(),
        }
    }

    fn word(mut self) -> Result<Word, WordError> {
        let mut word = Word::default();
        while let Some(c) = self.skip_whitespace() {
            if c != '{' {
                return Err(self.error(format!("expected '{{' to start a letter, found '{c}'")));
            }
            let open = self.column;
            self.bump();
            word.push(self.letter(open)?);
        }
        Ok(word)
    }

    /// The inside of one letter, after its `{`, up to and including `}`.
    fn letter(&mut self, open: usize) -> Result<PropSet, WordError> {
        let mut letter = PropSet::new();
        if self.skip_whitespace() == Some('}') {
            self.bump();
            return Ok(letter);
        }
        loop {
            letter.insert(self.proposition(open)?);
            match self.skip_whitespace() {
                Some('}') => {
                    self.bump();
                    return Ok(letter);
                }
                Some(',') => {
                    self.bump();
                    self.skip_whitespace();
                }
                None => return Err(self.unclosed(open)),
                other => {
                    return Err(self.error(format!(
                        "expected ',' or '}}', found {}",
                        Self::found(other)
                    )));
                }
            }
        }
    }

    fn unclosed(&self, open: usize) -> WordError {
        self.error(format!("the letter opened at column {open} is not closed"))
    }

    fn proposition(&mut self, open: usize) -> Result<String, WordError> {
        let start = self.column;
        let mut name = String::new();
        match self.chars.peek().copied() {
            Some(c) if c.is_ascii_lowercase() || c == '_' => {}
            None => return Err(self.unclosed(open)),
            other => {
                return Err(self.error(format!(
                    "expected a proposition ([a-z_][a-z0-9_]*), found {}",
                    Self::found(other)
                )));
            }
        }
        while let Some(c) = self
            .chars
            .peek()
            .copied()
            .filter(|&c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        {
            name.push(c);
            self.bump();
        }
        if name == "true" || name == "false" {
            return Err(WordError {
                column: start,
                message: format!("'{name}' is a constant, not a proposition"),
            });
        }
        Ok(name)
    }
}
